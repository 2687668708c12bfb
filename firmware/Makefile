# Host build of the portable firmware core (firmware/lib) and its tests.
#
#   make            build/libtrackerfw.so (ctypes API, capi/trackerfw.h),
#                   build/test_runner (C++ unit tests) and the two sketches
#                   compiled and linked against stubs/ (build/sketch_*)
#   make test       run the C++ unit tests ("N passed, N failed")
#   make sketches   only the sketch builds
#   make clean
#
# Cross build for the Teensy 4.x CPU (Cortex-M7) and the emulated run
# (needs gcc-arm-none-eabi, libnewlib-arm-none-eabi,
# libstdc++-arm-none-eabi-newlib, qemu-system-arm; scripts/setup.sh):
#
#   make cross        firmware/lib, both sketches (against stubs/) and the
#                     tests for the Cortex-M7, -Werror; checks that lib/ has
#                     no heap use and no static initialisers (cross/check_lib.sh)
#   make cross-test   the C++ unit tests built for QEMU's mps2-an500 board
#                     (cross/: start-up code, linker script), run under
#                     qemu-system-arm with semihosting ("N passed, N failed")
#   make cross-report size and worst-case stack tables (cross/report.py)
#
# The firmware itself is built for the Teensy by PlatformIO on a user's
# machine (see README.md); the cross build here uses the same CPU flags.

CXX ?= g++
# -ffp-contract=off in both builds: no fused multiply-add where the source has
# a multiply and an add, so the host and the Cortex-M7 (which has VFMA) round alike.
CXXFLAGS ?= -O2 -Wall -Wextra -Werror -std=c++17 -fPIC -ffp-contract=off
BUILD := build
CPPFLAGS_LIB := -Ilib

LIB_SRCS := $(wildcard lib/*.cpp)
LIB_OBJS := $(patsubst lib/%.cpp,$(BUILD)/lib/%.o,$(LIB_SRCS))
STUB_SRCS := $(wildcard stubs/*.cpp)
STUB_OBJS := $(patsubst stubs/%.cpp,$(BUILD)/stubs/%.o,$(STUB_SRCS))
HEADERS := $(wildcard lib/*.h) capi/trackerfw.h
STUB_HEADERS := $(wildcard stubs/*.h)

.PHONY: all test sketches clean

all: $(BUILD)/libtrackerfw.so $(BUILD)/test_runner $(BUILD)/vector_harness sketches

sketches: $(BUILD)/sketch_airborne $(BUILD)/sketch_gimbal

$(BUILD)/lib/%.o: lib/%.cpp $(HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) $(CPPFLAGS_LIB) -c $< -o $@

$(BUILD)/capi/trackerfw.o: capi/trackerfw.cpp $(HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) $(CPPFLAGS_LIB) -Icapi -c $< -o $@

$(BUILD)/libtrackerfw.so: $(LIB_OBJS) $(BUILD)/capi/trackerfw.o
	$(CXX) -shared -o $@ $^

$(BUILD)/tests/test_runner.o: tests/test_runner.cpp $(HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) $(CPPFLAGS_LIB) -c $< -o $@

$(BUILD)/test_runner: $(BUILD)/tests/test_runner.o $(LIB_OBJS)
	$(CXX) -o $@ $^

$(BUILD)/tests/vector_harness.o: tests/vector_harness.cpp $(HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) $(CPPFLAGS_LIB) -c $< -o $@

$(BUILD)/vector_harness: $(BUILD)/tests/vector_harness.o $(LIB_OBJS)
	$(CXX) -o $@ $^

# Sketches against the stub Arduino / SimpleFOC / sensor headers.
$(BUILD)/stubs/%.o: stubs/%.cpp $(STUB_HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -Istubs -c $< -o $@

$(BUILD)/sketch/%.o: %/src/main.cpp $(HEADERS) $(STUB_HEADERS)
	@mkdir -p $(dir $@)
	$(CXX) $(CXXFLAGS) -Istubs $(CPPFLAGS_LIB) -DTFW_HOST_STUBS -c $< -o $@

$(BUILD)/sketch_%: $(BUILD)/sketch/%.o $(STUB_OBJS) $(LIB_OBJS)
	$(CXX) -o $@ $^

test: $(BUILD)/test_runner
	./$(BUILD)/test_runner

clean:
	rm -rf $(BUILD)

# ---------------------------------------------------------------- cross build
# Teensy 4.0 / 4.1: i.MX RT1062, Cortex-M7 with the double-precision FPU
# (FPv5-D16), Thumb-2, hard-float ABI. No exceptions, no RTTI (as Teensyduino).
ARM_PREFIX ?= arm-none-eabi-
ARM_CXX := $(ARM_PREFIX)g++
ARM_CC := $(ARM_PREFIX)gcc
ARM_SIZE := $(ARM_PREFIX)size
QEMU ?= qemu-system-arm
MCU := -mcpu=cortex-m7 -mfpu=fpv5-d16 -mfloat-abi=hard -mthumb
XBUILD := $(BUILD)/cross
XCOMMON := $(MCU) -O2 -Wall -Wextra -Werror -ffp-contract=off -ffunction-sections -fdata-sections
XCXXFLAGS := $(XCOMMON) -std=c++17 -fno-exceptions -fno-rtti
# lib/ and the sketches also report per-function stack (.su) and call graphs (.ci),
# and warn (= fail) on any float silently promoted to double.
XSTACK := -fstack-usage -fcallgraph-info=su -Wdouble-promotion
XLINK := $(MCU) -nostartfiles --specs=rdimon.specs -T cross/mps2_an500.ld -Wl,--gc-sections

XLIB_OBJS := $(patsubst lib/%.cpp,$(XBUILD)/lib/%.o,$(LIB_SRCS))
XSTUB_OBJS := $(patsubst stubs/%.cpp,$(XBUILD)/stubs/%.o,$(STUB_SRCS))
XSTARTUP := $(XBUILD)/startup.o
SKETCHES := airborne gimbal

.PHONY: cross cross-test cross-report
.SECONDARY:

cross: $(XBUILD)/lib_checked $(XBUILD)/test_runner.elf $(XBUILD)/vector_harness.elf \
       $(patsubst %,$(XBUILD)/sketch_%.elf,$(SKETCHES))

$(XBUILD)/lib/%.o: lib/%.cpp $(HEADERS)
	@mkdir -p $(dir $@)
	$(ARM_CXX) $(XCXXFLAGS) $(XSTACK) $(CPPFLAGS_LIB) -c $< -o $@

$(XBUILD)/libtfw.a: $(XLIB_OBJS)
	rm -f $@
	$(ARM_PREFIX)ar rcs $@ $^

$(XBUILD)/lib_checked: $(XLIB_OBJS) cross/check_lib.sh
	ARM_PREFIX=$(ARM_PREFIX) sh cross/check_lib.sh $(XLIB_OBJS)
	@touch $@

$(XSTARTUP): cross/startup.c cross/semihost.h
	@mkdir -p $(dir $@)
	$(ARM_CC) $(XCOMMON) -std=c11 -c $< -o $@

$(XBUILD)/tests/%.o: tests/%.cpp $(HEADERS) cross/semihost.h
	@mkdir -p $(dir $@)
	$(ARM_CXX) $(XCXXFLAGS) $(CPPFLAGS_LIB) -Icross -c $< -o $@

$(XBUILD)/%.elf: $(XBUILD)/tests/%.o $(XSTARTUP) $(XBUILD)/libtfw.a cross/mps2_an500.ld
	$(ARM_CXX) $(XLINK) -Wl,-Map=$(XBUILD)/$*.map -o $@ $< $(XSTARTUP) $(XBUILD)/libtfw.a -lm

# The sketches, compiled for the M7 against the stub headers and linked with
# the stubs (for the size report's "ours" part: see cross/report.py).
$(XBUILD)/stubs/%.o: stubs/%.cpp $(STUB_HEADERS)
	@mkdir -p $(dir $@)
	$(ARM_CXX) $(XCXXFLAGS) -Istubs -c $< -o $@

$(XBUILD)/sketch/%.o: %/src/main.cpp $(HEADERS) $(STUB_HEADERS)
	@mkdir -p $(dir $@)
	$(ARM_CXX) $(XCXXFLAGS) $(XSTACK) -Istubs $(CPPFLAGS_LIB) -DTFW_HOST_STUBS -c $< -o $@

$(XBUILD)/sketch_%.elf: $(XBUILD)/sketch/%.o $(XSTUB_OBJS) $(XSTARTUP) $(XBUILD)/libtfw.a cross/mps2_an500.ld
	$(ARM_CXX) $(XLINK) -Wl,-Map=$(XBUILD)/sketch_$*.map -o $@ $< $(XSTUB_OBJS) $(XSTARTUP) \
	    $(XBUILD)/libtfw.a -lm

QEMU_RUN := timeout 300 $(QEMU) -M mps2-an500 -cpu cortex-m7 -nographic -monitor none \
            -serial none -semihosting-config enable=on,target=native

cross-test: cross
	$(QEMU_RUN) -kernel $(XBUILD)/test_runner.elf

cross-report: cross
	python3 cross/report.py $(XBUILD)

