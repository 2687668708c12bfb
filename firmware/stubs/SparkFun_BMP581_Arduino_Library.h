// Host stub of the SparkFun BMP581 library API used by firmware/airborne.
#pragma once

#include <Arduino.h>
#include <Wire.h>

constexpr int8_t BMP5_OK = 0;
constexpr int8_t BMP5_E_NULL_PTR = -1;
constexpr uint8_t BMP581_I2C_ADDRESS_DEFAULT = 0x47;
constexpr uint8_t BMP581_I2C_ADDRESS_SECONDARY = 0x46;

struct bmp5_sensor_data {
  float pressure;     // Pa
  float temperature;  // deg C
};

class BMP581 {
 public:
  int8_t beginI2C(uint8_t address = BMP581_I2C_ADDRESS_DEFAULT, TwoWire& wire = Wire);
  int8_t getSensorData(bmp5_sensor_data* data);

 private:
  TwoWire* wire_ = nullptr;
};
