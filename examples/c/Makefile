# Build the plain-C example against the generated model.
#   make                      compiles generated/c/cablesus_generated.c too (about a minute at -O2)
#   make LIB=/path/to/libcablesus_generated.so   links a library already built from it
GEN    ?= ../../generated/c
CC     ?= gcc
CFLAGS ?= -O2 -std=c99 -Wall
LIB    ?=

closed_loop_demo: main.c
ifeq ($(LIB),)
	$(CC) $(CFLAGS) -I$(GEN) main.c $(GEN)/cablesus_generated.c -lm -o $@
else
	$(CC) $(CFLAGS) -I$(GEN) main.c $(LIB) -Wl,-rpath,$(dir $(LIB)) -lm -o $@
endif

clean:
	rm -f closed_loop_demo

.PHONY: clean
