// Host stub of the SparkFun u-blox GNSS v3 API used by firmware/airborne.
// The stub reports a fixed 3D fix at 10 Hz.
#pragma once

#include <Arduino.h>

constexpr uint8_t COM_TYPE_UBX = 0x01;
constexpr uint8_t COM_TYPE_NMEA = 0x02;

class SFE_UBLOX_GNSS_SERIAL {
 public:
  bool begin(Stream& port, uint16_t max_wait_ms = 1100, bool assume_success = false);
  bool setSerialRate(uint32_t baud, uint8_t uart_port = 1, uint8_t layer = 7,
                     uint16_t max_wait_ms = 1100);
  bool setUART1Output(uint8_t com_settings, uint8_t layer = 7, uint16_t max_wait_ms = 1100);
  bool setNavigationFrequency(uint8_t hz, uint8_t layer = 7, uint16_t max_wait_ms = 1100);
  bool setAutoPVT(bool enabled, uint8_t layer = 7, uint16_t max_wait_ms = 1100);
  bool getPVT(uint16_t max_wait_ms = 1100);
  uint32_t getTimeOfWeek(uint16_t = 1100) { return itow_ms_; }
  int32_t getLatitude(uint16_t = 1100) { return 473977420; }
  int32_t getLongitude(uint16_t = 1100) { return 85455940; }
  int32_t getAltitude(uint16_t = 1100) { return 500000; }
  int32_t getAltitudeMSL(uint16_t = 1100) { return 452000; }
  int32_t getNedNorthVel(uint16_t = 1100) { return 0; }
  int32_t getNedEastVel(uint16_t = 1100) { return 0; }
  int32_t getNedDownVel(uint16_t = 1100) { return 0; }
  uint32_t getHorizontalAccEst(uint16_t = 1100) { return 1500; }
  uint32_t getVerticalAccEst(uint16_t = 1100) { return 2500; }
  uint32_t getSpeedAccEst(uint16_t = 1100) { return 100; }
  uint8_t getFixType(uint16_t = 1100) { return 3; }
  bool getGnssFixOk(uint16_t = 1100) { return true; }
  uint8_t getSIV(uint16_t = 1100) { return 14; }

 private:
  Stream* port_ = nullptr;
  uint8_t rate_hz_ = 1;
  uint64_t next_us_ = 0;
  uint32_t itow_ms_ = 345600000;
};
