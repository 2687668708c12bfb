// Airborne beacon, Teensy 4.0: ICM-20948 (DMP quaternion + accelerometer)
// on SPI1, u-blox NEO-M9N on Serial2 (NAV-PVT at 10 Hz), BMP581 barometer on
// Wire2, XBee 802.15.4 (transparent mode) on Serial3 at 230 400 baud.
//
// A thin sketch: the EKF, the exact WGS-84 conversion and the telemetry
// frames (docs/wire/beacon-frames.md) live in firmware/lib/beacon_core.* and
// are tested on the host. Wiring, build, flash and calibration: ../README.md.
#include <Arduino.h>
#include <SPI.h>
#include <Wire.h>

#include <ICM_20948.h>
#include <SparkFun_BMP581_Arduino_Library.h>
#include <SparkFun_u-blox_GNSS_v3.h>

#include "beacon_core.h"
#include "crc16.h"
#include "text_out.h"

// Build options (platformio.ini build_flags):
#ifndef BEACON_FRAME_VERSION
#define BEACON_FRAME_VERSION 2  // 1 = the original 34-byte frame, for old ground stations
#endif
#ifndef BEACON_ID
#define BEACON_ID 1
#endif
#ifndef BEACON_FRAME_INTERVAL_MS
#define BEACON_FRAME_INTERVAL_MS 0  // 0 = one frame per IMU sample; 100 = the paper's pattern
#endif

namespace {

constexpr int kImuCs = 0;                  // SPI1 CS (MOSI1 26, MISO1 1, SCK1 27)
constexpr uint32_t kXbeeBaud = 230400;     // Serial3: RX3 15, TX3 14
constexpr uint32_t kGpsBaud = 115200;      // Serial2: RX2 7, TX2 8
constexpr float kAccelLsbPerG = 8192.0f;   // DMP raw accel is +-4 g: check at rest (README)
constexpr float kG = 9.80665f;
constexpr uint32_t kBaroPeriodMs = 100;

ICM_20948_SPI imu;
SFE_UBLOX_GNSS_SERIAL gnss;
BMP581 baro;

tfw::beacon::BeaconConfig make_config() {
  tfw::beacon::BeaconConfig cfg;
  cfg.frame_version = BEACON_FRAME_VERSION;
  cfg.beacon_id = BEACON_ID;
  cfg.frame_interval_ms = BEACON_FRAME_INTERVAL_MS;
  return cfg;
}

tfw::beacon::BeaconCore core(make_config());
tfw::beacon::Quat attitude;
bool have_attitude = false;
uint32_t last_imu_us = 0, last_baro_ms = 0, last_diag_ms = 0;
uint32_t imu_samples = 0, frames_dropped = 0;
float last_f[3] = {0.0f, 0.0f, 0.0f};  // for the calibration print
bool baro_ok = false;

void usb_line(const tfw::TextLine& t) { Serial.println(t.data()); }

// The DMP's sensor axes -> body FRD (x forward, y right, z down). Written for
// the board mounted with its x arrow forward and the chip facing up; change
// here for another mounting and verify with the README's calibration steps.
void dmp_to_frd(float sx, float sy, float sz, float out[3]) {
  out[0] = sx;
  out[1] = -sy;
  out[2] = -sz;
}

// The DMP quaternion q_s rotates sensor axes into the DMP's world frame,
// assumed ENU here. Body FRD from sensor is a half turn about x (C_SB), NED
// from ENU a half turn about (1, 1, 0)/sqrt(2) (C_NW), so
// q_NB = q_NW * q_s * q_SB = (w + c, a + b, a - b, w - c) / sqrt(2) for
// q_s = (w, a, b, c). Verify with the README's calibration steps.
tfw::beacon::Quat dmp_quat_to_ned(double a, double b, double c) {
  double w = 1.0 - (a * a + b * b + c * c);
  w = w > 0.0 ? sqrt(w) : 0.0;
  const double s = 0.70710678118654752;
  tfw::beacon::Quat q;
  q.w = static_cast<float>(s * (w + c));
  q.x = static_cast<float>(s * (a + b));
  q.y = static_cast<float>(s * (a - b));
  q.z = static_cast<float>(s * (w - c));
  return q;
}

void poll_gnss() {
  if (!gnss.getPVT()) return;
  tfw::beacon::NavPvt p;
  p.itow_ms = gnss.getTimeOfWeek();
  p.lat_deg7 = gnss.getLatitude();
  p.lon_deg7 = gnss.getLongitude();
  p.height_hae_mm = gnss.getAltitude();
  p.height_msl_mm = gnss.getAltitudeMSL();
  p.vel_n_mms = gnss.getNedNorthVel();
  p.vel_e_mms = gnss.getNedEastVel();
  p.vel_d_mms = gnss.getNedDownVel();
  p.h_acc_mm = gnss.getHorizontalAccEst();
  p.v_acc_mm = gnss.getVerticalAccEst();
  p.s_acc_mms = gnss.getSpeedAccEst();
  p.fix_type = gnss.getFixType();
  p.gnss_fix_ok = gnss.getGnssFixOk();
  p.num_sv = gnss.getSIV();
  core.on_gps(p);
}

void poll_baro(uint32_t now_ms) {
  if (!baro_ok || static_cast<uint32_t>(now_ms - last_baro_ms) < kBaroPeriodMs) return;
  last_baro_ms = now_ms;
  bmp5_sensor_data d = {0, 0};
  if (baro.getSensorData(&d) == BMP5_OK) core.on_baro(d.pressure);
}

void poll_imu(uint32_t now_ms) {
  icm_20948_DMP_data_t data;
  imu.readDMPdataFromFIFO(&data);
  if (imu.status != ICM_20948_Stat_Ok && imu.status != ICM_20948_Stat_FIFOMoreDataAvail) return;
  if ((data.header & DMP_header_bitmap_Quat9) != 0) {
    attitude = dmp_quat_to_ned(data.Quat9.Data.Q1 / 1073741824.0, data.Quat9.Data.Q2 / 1073741824.0,
                               data.Quat9.Data.Q3 / 1073741824.0);
    have_attitude = true;
  }
  if ((data.header & DMP_header_bitmap_Accel) == 0 || !have_attitude) return;
  const float scale = kG / kAccelLsbPerG;
  float f[3];
  dmp_to_frd(data.Raw_Accel.Data.X * scale, data.Raw_Accel.Data.Y * scale,
             data.Raw_Accel.Data.Z * scale, f);
  last_f[0] = f[0];
  last_f[1] = f[1];
  last_f[2] = f[2];
  const uint32_t now_us = micros();
  const float dt = last_imu_us == 0 ? 0.0f : (now_us - last_imu_us) * 1e-6f;
  last_imu_us = now_us;
  ++imu_samples;
  uint8_t frame[tfw::beacon::kV2FrameSize];
  const size_t n = core.on_imu(now_ms, attitude, f, dt, frame, sizeof frame);
  if (n == 0) return;
  if (Serial3.availableForWrite() < static_cast<int>(n)) {
    ++frames_dropped;  // never block the IMU loop on the radio
    return;
  }
  Serial3.write(frame, n);
}

void diagnostics(uint32_t now_ms) {
  if (static_cast<uint32_t>(now_ms - last_diag_ms) < 1000) return;
  last_diag_ms = now_ms;
  const tfw::ekf::Ekf9& e = core.ekf();
  tfw::TextLine t;
  t.str("imu ").u32(imu_samples).str(" Hz, frames ").u32(core.frames_sent())
      .str(" dropped ").u32(frames_dropped);
  usb_line(t);
  imu_samples = 0;
  t.clear();
  t.str("accel frd ").fixed(last_f[0], 2).ch(' ').fixed(last_f[1], 2).ch(' ').fixed(last_f[2], 2)
      .str(" |f| ").fixed(sqrt(last_f[0] * last_f[0] + last_f[1] * last_f[1] + last_f[2] * last_f[2]), 3)
      .str(" quat ").fixed(attitude.w, 3).ch(' ').fixed(attitude.x, 3).ch(' ').fixed(attitude.y, 3)
      .ch(' ').fixed(attitude.z, 3);
  usb_line(t);
  t.clear();
  t.str("ekf ").str(e.initialised() ? "ned " : "waiting ").fixed(e.x()[0], 2).ch(' ')
      .fixed(e.x()[1], 2).ch(' ').fixed(e.x()[2], 2).str(" gps ok ").u32(e.stats().gps_accepted)
      .str(" spike ").u32(e.stats().gps_rejected_spike).str(" mahal ")
      .u32(e.stats().gps_rejected_mahalanobis);
  usb_line(t);
}

bool start_imu() {
  imu.begin(kImuCs, SPI1);
  if (imu.status != ICM_20948_Stat_Ok) return false;
  bool ok = imu.initializeDMP() == ICM_20948_Stat_Ok;
  ok &= imu.enableDMPSensor(INV_ICM20948_SENSOR_ORIENTATION) == ICM_20948_Stat_Ok;
  ok &= imu.enableDMPSensor(INV_ICM20948_SENSOR_RAW_ACCELEROMETER) == ICM_20948_Stat_Ok;
  // ODR value = DMP rate / wanted rate - 1; 1 gives ~112 Hz (check the printed rate).
  ok &= imu.setDMPODRrate(DMP_ODR_Reg_Quat9, 1) == ICM_20948_Stat_Ok;
  ok &= imu.setDMPODRrate(DMP_ODR_Reg_Accel, 1) == ICM_20948_Stat_Ok;
  ok &= imu.enableFIFO() == ICM_20948_Stat_Ok;
  ok &= imu.enableDMP() == ICM_20948_Stat_Ok;
  ok &= imu.resetDMP() == ICM_20948_Stat_Ok;
  ok &= imu.resetFIFO() == ICM_20948_Stat_Ok;
  return ok;
}

bool start_gnss() {
  Serial2.begin(38400);  // the receiver's default
  if (!gnss.begin(Serial2)) return false;
  gnss.setSerialRate(kGpsBaud);
  Serial2.begin(kGpsBaud);
  delay(100);
  if (!gnss.begin(Serial2)) return false;
  gnss.setUART1Output(COM_TYPE_UBX);
  gnss.setNavigationFrequency(10);
  gnss.setAutoPVT(true);
  return true;
}

}  // namespace

void setup() {
  Serial.begin(115200);  // USB: diagnostics only
  Serial3.begin(kXbeeBaud);
  SPI1.begin();
  Wire2.begin();
  if (!tfw::crc16_self_test()) {
    Serial.println("FATAL: CRC self-test failed, not transmitting");
    while (true) delay(1000);
  }
  Serial.println(start_imu() ? "imu: DMP ok" : "imu: FAILED");
  Serial.println(start_gnss() ? "gnss: ok, NAV-PVT 10 Hz" : "gnss: FAILED");
  baro_ok = baro.beginI2C(BMP581_I2C_ADDRESS_DEFAULT, Wire2) == BMP5_OK;
  Serial.println(baro_ok ? "baro: ok" : "baro: FAILED (EKF runs without it)");
}

void loop() {
  const uint32_t now_ms = millis();
  poll_gnss();
  poll_baro(now_ms);
  poll_imu(now_ms);
  diagnostics(now_ms);
}
