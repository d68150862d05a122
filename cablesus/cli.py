"""The ``cablesus`` command line."""

from __future__ import annotations

import argparse
import sys

from cablesus import loader


def _info(args: argparse.Namespace) -> int:
    man = loader.manifest()
    print(f"generated/ from derivation sources {man['sources_sha256'][:16]}… "
          f"(CasADi {man['tools']['casadi']}, SymPy {man['tools']['sympy']})")
    for name, fn in man["functions"].items():
        ins = ", ".join(f"{i['name']}[{i['shape'][0]}x{i['shape'][1]}]" for i in fn["inputs"])
        outs = ", ".join(f"{o['name']}[{o['shape'][0]}x{o['shape'][1]}]" for o in fn["outputs"])
        print(f"  {name}({ins}) -> {outs}   {fn['n_instructions']} instructions")
        print(f"      {fn['doc']}")
    st = loader.status()
    print(f"C source matches manifest: {'yes' if st['c_source_matches_manifest'] else 'NO'}")
    print(f"compiler: {st['compiler'] or 'none found'}")
    built = "built and verified" if st["library_built_and_verified"] else "not built yet"
    print(f"compiled library: {st['library']} ({built})")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cablesus", description="cable-suspended ball-plate toolchain")
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("info", help="generated functions, their signatures and the compiled library").set_defaults(
        func=_info)
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except loader.LoaderError as exc:
        print(f"cablesus: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
