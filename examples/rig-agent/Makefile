# The portable rig agent: `make` builds it (C99, no heap) with the system C compiler into
# $(BUILD); `make test` also runs the console's protocol checks against it (tests/rig_agent.rs,
# the same checks `labconsole emulate` passes).
CC ?= cc
CFLAGS ?= -O2
WARN = -std=c99 -Wall -Wextra -pedantic -Werror
BUILD ?= build

all: $(BUILD)/rig-agent

$(BUILD)/rig-agent: main.c rig_agent.c rig_agent.h
	mkdir -p $(BUILD)
	$(CC) $(WARN) $(CFLAGS) -o $@ main.c rig_agent.c -lm

test: $(BUILD)/rig-agent
	cd ../.. && cargo test --profile ci --test integration -- rig_agent::

clean:
	rm -rf $(BUILD)

.PHONY: all test clean
