# hoap3_ctl: a C99 controller on SocketCAN, its frame code generated from the DBC.
#
#   make                 # build/hoap3_ctl (and the test drivers)
#   make HIL=/path/to/.venv/bin/hil PYTHON=/path/to/.venv/bin/python
#   make clean
#
# The build writes the DBC of each profile with `$(HIL) dbc`, generates its pack/unpack code
# with `cantools generate_c_source` and its schedule (HilPhase, HilCycleTime_us) with
# tools/dbc_schedule.py, then compiles everything with -Wall -Wextra -Werror.

PYTHON ?= python3
HIL ?= hil
CANTOOLS ?= $(PYTHON) -m cantools
CC ?= cc
CFLAGS ?= -O2
WARN := -std=c99 -Wall -Wextra -Werror -pedantic
B ?= build
PROFILES := fd classic
# the DBCs in this checkout, if it is one: a changed contract rebuilds the generated code
DBC_SOURCES := $(wildcard ../../canlink/hoap3_*.dbc)

GEN_C := $(PROFILES:%=$(B)/hoap3_%.c)
GEN_H := $(PROFILES:%=$(B)/hoap3_%.h) $(PROFILES:%=$(B)/hoap3_%_schedule.h)
CORE := src/controller.c src/e2e.c src/law.c src/profile.c src/profile_fd.c src/profile_classic.c \
        src/report.c
CORE_O := $(CORE:src/%.c=$(B)/%.o) $(GEN_C:.c=.o)

all: $(B)/hoap3_ctl $(B)/vectors $(B)/ctl_replay

$(B)/hoap3_%.dbc: $(DBC_SOURCES) | $(B)
	$(HIL) dbc -o $@ --profile $*

# cantools writes hoap3_<profile>.c and .h together
$(B)/hoap3_%.c: $(B)/hoap3_%.dbc
	$(CANTOOLS) generate_c_source --use-round -o $(B) $<

$(B)/hoap3_%.h: $(B)/hoap3_%.c
	@test -f $@

$(B)/hoap3_%_schedule.h: $(B)/hoap3_%.dbc tools/dbc_schedule.py
	$(PYTHON) tools/dbc_schedule.py $< > $@.tmp && mv $@.tmp $@

$(B)/%.o: src/%.c $(GEN_H) $(wildcard src/*.h) | $(B)
	$(CC) $(WARN) $(CFLAGS) -I$(B) -Isrc -c $< -o $@

$(B)/hoap3_%.o: $(B)/hoap3_%.c $(B)/hoap3_%.h
	$(CC) $(WARN) $(CFLAGS) -I$(B) -c $< -o $@

$(B)/tests_%.o: tests/%.c $(GEN_H) $(wildcard src/*.h) | $(B)
	$(CC) $(WARN) $(CFLAGS) -I$(B) -Isrc -c $< -o $@

$(B)/hoap3_ctl: $(B)/main.o $(B)/canio_linux.o $(CORE_O)
	$(CC) $(CFLAGS) -o $@ $^ -lm

$(B)/vectors: $(B)/tests_vectors.o $(CORE_O)
	$(CC) $(CFLAGS) -o $@ $^ -lm

$(B)/ctl_replay: $(B)/tests_ctl_replay.o $(CORE_O)
	$(CC) $(CFLAGS) -o $@ $^ -lm

$(B):
	mkdir -p $@

clean:
	rm -rf $(B)

.PHONY: all clean
.SECONDARY:
