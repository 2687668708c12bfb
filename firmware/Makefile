# Host build of the portable firmware core (firmware/lib) and its tests.
#
#   make            build/libtrackerfw.so (ctypes API, capi/trackerfw.h),
#                   build/test_runner (C++ unit tests) and the two sketches
#                   compiled and linked against stubs/ (build/sketch_*)
#   make test       run the C++ unit tests ("N passed, N failed")
#   make sketches   only the sketch builds
#   make clean
#
# Nothing here builds for the Teensy: that is PlatformIO's job on a user's
# machine (see README.md).

CXX ?= g++
CXXFLAGS ?= -O2 -Wall -Wextra -Werror -std=c++17 -fPIC
BUILD := build
CPPFLAGS_LIB := -Ilib

LIB_SRCS := $(wildcard lib/*.cpp)
LIB_OBJS := $(patsubst lib/%.cpp,$(BUILD)/lib/%.o,$(LIB_SRCS))
STUB_SRCS := $(wildcard stubs/*.cpp)
STUB_OBJS := $(patsubst stubs/%.cpp,$(BUILD)/stubs/%.o,$(STUB_SRCS))
HEADERS := $(wildcard lib/*.h) capi/trackerfw.h
STUB_HEADERS := $(wildcard stubs/*.h)

.PHONY: all test sketches clean

all: $(BUILD)/libtrackerfw.so $(BUILD)/test_runner sketches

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
