// The airborne beacon's logic, free of Arduino and sensor libraries: the
// sketch (firmware/airborne/src/main.cpp) reads the IMU's DMP (quaternion +
// accelerometer), the u-blox receiver (NAV-PVT) and the barometer and hands
// the readings here; this core runs the 9-state EKF on exact WGS-84 NED
// coordinates and assembles the telemetry frames.
//
// Frames carry the receiver's own solution (position, velocity, accuracies,
// iTOW), not the EKF estimate: the ground station fuses them as measurements
// with their stated accuracy, and a filtered input would be double-counted.
// The EKF serves the on-board consumers (the stabiliser, diagnostics) and
// reports through stats()/ekf().
//
// Frame pattern (frame_interval_ms): 0 = one frame per IMU sample (~112 Hz)
// with gps_fresh set on the first frame after each new NAV-PVT; N = one frame
// every N ms (the paper's 100 ms pattern). Both patterns exist in the field.
#pragma once

#include <cstddef>
#include <cstdint>

#include "ekf9.h"
#include "geodesy.h"
#include "telemetry_frame.h"

namespace tfw {
namespace beacon {

struct BeaconConfig {
  uint8_t frame_version = 2;  // 1: the original 34-byte frame; 2: ours (iTOW, id, HAE)
  uint16_t beacon_id = 1;
  uint16_t frame_interval_ms = 0;
  ekf::Config ekf{};
};

// Pressure altitude (ISA, standard sea-level pressure), m.
double pressure_altitude_m(double pressure_pa);

class BeaconCore {
 public:
  explicit BeaconCore(const BeaconConfig& cfg = BeaconConfig()) : cfg_(cfg), ekf_(cfg.ekf) {}

  // A new NAV-PVT solution. Valid fixes (3D / GNSS+DR with gnssFixOK) feed the
  // EKF; the first sets the NED origin. Every solution is sent (fresh) in the
  // next frame; the ground validates by fix type. Returns the EKF's verdict
  // (RejectedInvalid for an invalid fix).
  ekf::GpsResult on_gps(const NavPvt& pvt);
  // Barometer pressure in Pa.
  ekf::BaroResult on_baro(double pressure_pa);
  // One IMU sample: attitude (body -> NED) and specific force (body FRD,
  // m/s^2) at now_ms. Writes a frame into `out` when one is due and returns
  // its size (0 when none is due or `cap` is too small).
  size_t on_imu(uint32_t now_ms, const Quat& q, const float accel_body_mps2[3], float dt_s,
                uint8_t* out, size_t cap);

  const ekf::Ekf9& ekf() const { return ekf_; }
  const geo::LocalNed& frame() const { return ned_; }
  uint16_t next_frame_id() const { return frame_id_; }
  uint32_t frames_sent() const { return frames_sent_; }

 private:
  BeaconConfig cfg_;
  ekf::Ekf9 ekf_;
  geo::LocalNed ned_;
  NavPvt last_pvt_{};
  bool fresh_pending_ = false;
  bool have_frame_time_ = false;
  uint32_t last_frame_ms_ = 0;
  uint16_t frame_id_ = 0;
  uint32_t frames_sent_ = 0;
};

}  // namespace beacon
}  // namespace tfw
