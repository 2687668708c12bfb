// Host stub of the Teensy SPI API used by the sketches.
#pragma once

#include <Arduino.h>

class SPIClass {
 public:
  explicit SPIClass(int bus) : bus_(bus) {}
  void begin() { begun_ = true; }
  int bus() const { return bus_; }
  bool begun() const { return begun_; }

 private:
  int bus_;
  bool begun_ = false;
};

extern SPIClass SPI;
extern SPIClass SPI1;
extern SPIClass SPI2;
