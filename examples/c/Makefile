# Build the plain-C example against the generated model.
#   make                      compiles the generated C units it uses (about 30 s at -O2)
#   make LIB=/path/to/libcablesus_closed_loop.so   links a library already built from them
GEN    ?= ../../generated/c
CC     ?= gcc
CFLAGS ?= -O2 -std=c99 -Wall
LIB    ?=
UNITS  := $(GEN)/cablesus_closed_loop.c

closed_loop_demo: main.c
ifeq ($(LIB),)
	$(CC) $(CFLAGS) -I$(GEN) main.c $(UNITS) -lm -o $@
else
	$(CC) $(CFLAGS) -I$(GEN) main.c $(LIB) -Wl,-rpath,$(dir $(LIB)) -lm -o $@
endif

clean:
	rm -f closed_loop_demo

.PHONY: clean
