CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -pedantic

# The whole build: the example and the core, nothing else.
attitude: attitude.c ../../csrc/optosphere.c ../../csrc/optosphere.h
	$(CC) $(CFLAGS) -I../../csrc attitude.c ../../csrc/optosphere.c -lm -o $@

clean:
	rm -f attitude
