// Implementations behind the stub headers (host only).
#include <Arduino.h>
#include <ICM_20948.h>
#include <SPI.h>
#include <SimpleFOC.h>
#include <SparkFun_BMP581_Arduino_Library.h>
#include <SparkFun_u-blox_GNSS_v3.h>
#include <Wire.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>

uint64_t tfw_stub_now_us = 0;

uint32_t micros() { return static_cast<uint32_t>(tfw_stub_now_us); }
uint32_t millis() { return static_cast<uint32_t>(tfw_stub_now_us / 1000u); }
void delay(uint32_t ms) { tfw_stub_now_us += static_cast<uint64_t>(ms) * 1000u; }
void delayMicroseconds(uint32_t us) { tfw_stub_now_us += us; }
void pinMode(uint8_t, uint8_t) {}
void digitalWrite(uint8_t, uint8_t) {}

size_t Stream::print(const char* s) {
  return write(reinterpret_cast<const uint8_t*>(s), std::strlen(s));
}
size_t Stream::println(const char* s) { return print(s) + print("\r\n"); }

namespace {

std::deque<uint8_t>& rx_queue(const HardwareSerial* port) {
  static std::deque<uint8_t> queues[4];
  if (port == &Serial) return queues[0];
  if (port == &Serial1) return queues[1];
  if (port == &Serial2) return queues[2];
  return queues[3];
}

}  // namespace

int HardwareSerial::available() { return static_cast<int>(rx_queue(this).size()); }

int HardwareSerial::read() {
  auto& q = rx_queue(this);
  if (q.empty()) return -1;
  const int b = q.front();
  q.pop_front();
  return b;
}

size_t HardwareSerial::write(const uint8_t* data, size_t len) {
  const char* to_stdout = std::getenv("TFW_STUB_STDOUT");
  const bool out = std::strcmp(to_stdout != nullptr ? to_stdout : "Serial", name_) == 0;
  return std::fwrite(data, 1, len, out ? stdout : stderr);
}

void HardwareSerial::stub_feed(const uint8_t* data, size_t len) {
  auto& q = rx_queue(this);
  for (size_t i = 0; i < len; ++i) q.push_back(data[i]);
}

HardwareSerial Serial("Serial");
HardwareSerial Serial1("Serial1");
HardwareSerial Serial2("Serial2");
HardwareSerial Serial3("Serial3");
SPIClass SPI(0);
SPIClass SPI1(1);
SPIClass SPI2(2);
TwoWire Wire(0);
TwoWire Wire1(1);
TwoWire Wire2(2);

// ---- SimpleFOC
MagneticSensorSPIConfig_s AS5048_SPI = {1, 1000000, 14, 0x3FFF, 13, 14, 15};

int BLDCMotor::initFOC() {
  zero_electric_angle = 1.2345f;
  sensor_direction = Direction::CW;
  enabled = 1;
  last_us_ = tfw_stub_now_us;
  return 1;
}

void BLDCMotor::loopFOC() {
  if (sensor == nullptr) return;
  const double dt = (tfw_stub_now_us - last_us_) * 1e-6;
  last_us_ = tfw_stub_now_us;
  const float vq = enabled ? voltage.q : 0.0f;
  const float acc = 20.0f * vq - 5.0f * sensor->velocity_;
  sensor->velocity_ += static_cast<float>(acc * dt);
  sensor->angle_ += static_cast<float>(sensor->velocity_ * dt);
}

void BLDCMotor::move(float new_target) {
  target = new_target;
  float v = new_target;
  if (v > voltage_limit) v = voltage_limit;
  if (v < -voltage_limit) v = -voltage_limit;
  voltage.q = v;
  voltage.d = 0.0f;
  if (sensor != nullptr) {
    shaft_angle = sensor->getAngle();
    shaft_velocity = sensor->getVelocity();
  }
}

// ---- ICM-20948: level and still, 112 Hz
ICM_20948_Status_e ICM_20948_SPI::begin(uint8_t, SPIClass&, uint32_t) {
  status = ICM_20948_Stat_Ok;
  return status;
}

ICM_20948_Status_e ICM_20948_SPI::readDMPdataFromFIFO(icm_20948_DMP_data_t* d) {
  if (tfw_stub_now_us < next_us_) {
    status = ICM_20948_Stat_FIFONoDataAvail;
    return status;
  }
  next_us_ = tfw_stub_now_us + 8929;  // 112 Hz
  std::memset(d, 0, sizeof *d);
  d->header = DMP_header_bitmap_Quat9 | DMP_header_bitmap_Accel;
  d->Raw_Accel.Data.Z = 8192;  // +1 g on the sensor's z (chip up) at rest
  status = ICM_20948_Stat_Ok;
  return status;
}

// ---- u-blox
bool SFE_UBLOX_GNSS_SERIAL::begin(Stream& port, uint16_t, bool) {
  port_ = &port;
  return true;
}
bool SFE_UBLOX_GNSS_SERIAL::setSerialRate(uint32_t, uint8_t, uint8_t, uint16_t) { return true; }
bool SFE_UBLOX_GNSS_SERIAL::setUART1Output(uint8_t, uint8_t, uint16_t) { return true; }
bool SFE_UBLOX_GNSS_SERIAL::setNavigationFrequency(uint8_t hz, uint8_t, uint16_t) {
  rate_hz_ = hz > 0 ? hz : 1;
  return true;
}
bool SFE_UBLOX_GNSS_SERIAL::setAutoPVT(bool, uint8_t, uint16_t) { return true; }
bool SFE_UBLOX_GNSS_SERIAL::getPVT(uint16_t) {
  if (tfw_stub_now_us < next_us_) return false;
  next_us_ = tfw_stub_now_us + 1000000u / rate_hz_;
  itow_ms_ += 1000u / rate_hz_;
  return true;
}

// ---- BMP581
int8_t BMP581::beginI2C(uint8_t, TwoWire& wire) {
  wire_ = &wire;
  return BMP5_OK;
}
int8_t BMP581::getSensorData(bmp5_sensor_data* d) {
  if (d == nullptr) return BMP5_E_NULL_PTR;
  d->pressure = 95000.0f;
  d->temperature = 21.0f;
  return BMP5_OK;
}
