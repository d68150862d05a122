"""The generated model: a family's artifacts, the compiled libraries in a private cache, the loader's
backend choice, the families for N != 3 derived on first use."""
