// Host stub of the Teensy Wire (I2C) API used by the sketches.
#pragma once

#include <Arduino.h>

class TwoWire {
 public:
  explicit TwoWire(int bus) : bus_(bus) {}
  void begin() { begun_ = true; }
  void setClock(uint32_t hz) { clock_ = hz; }
  int bus() const { return bus_; }
  bool begun() const { return begun_; }

 private:
  int bus_;
  bool begun_ = false;
  uint32_t clock_ = 100000;
};

extern TwoWire Wire;
extern TwoWire Wire1;
extern TwoWire Wire2;
