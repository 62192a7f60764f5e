CC ?= cc
CFLAGS ?= -std=c99 -O2 -Wall -Wextra -pedantic

# The whole build: the example and the core, nothing else.
SRC = ../../csrc/optosphere.c ../../csrc/osp_monitor.c
attitude: attitude.c $(SRC) ../../csrc/optosphere.h ../../csrc/osp_monitor.h
	$(CC) $(CFLAGS) -I../../csrc attitude.c $(SRC) -lm -o $@

clean:
	rm -f attitude link_stream

# Streaming link frames (docs/link.md): the example and the link codec.
link_stream: link_stream.c ../../csrc/osp_link.c ../../csrc/osp_link.h
	$(CC) $(CFLAGS) -I../../csrc link_stream.c ../../csrc/osp_link.c -o $@
