// The gimbal controller's logic, free of Arduino and SimpleFOC: the sketch
// (firmware/gimbal/src/main.cpp) reads the encoders and runs SimpleFOC's
// commutation (loopFOC, torque/voltage mode); everything above that is here.
//
// Per control tick (2 kHz):
//   1. the fault state machine steps on the raw shaft velocity and angle
//      (per-axis isolation, or a whole-board halt like the original's) and prints
//      the firmware's text lines (SPIKE / GLITCH / RUNAWAY / HALT and the
//      "=FAULT DUMP [E]: vel\tangle\tVq" block of the last 8 samples, with
//      the Vq applied during the previous tick); an axis whose reading is
//      non-finite is not driven;
//   2. the notch filters (4.85 Hz, 1 Hz wide) clean elevation angle and
//      velocity and azimuth angle;
//   3. the commanded target (last `E`/`A` line, clamped to the travel
//      limits) passes a slew limiter; on every (re-)enable the target and
//      the limiter restart at the current shaft angle;
//   4. elevation: angle P -> velocity setpoint (|.| <= 8 rad/s) -> velocity
//      PI -> Vq (|.| <= 8 V); azimuth: angle PID straight to Vq (|.| <= 11 V),
//      the original's cascade and no-cascade structures;
//   5. every feedback_every_ticks ticks a feedback frame (v1 or v2) goes out.
// Text lines and frames go to one ByteSink in stream order, as on the USB link.
#pragma once

#include <cstddef>
#include <cstdint>

#include "fault_machine.h"
#include "feedback_frame.h"
#include "gimbal_command.h"
#include "notch.h"
#include "pid.h"
#include "slew_limiter.h"
#include "text_out.h"

namespace tfw {
namespace gimbal {

class ByteSink {
 public:
  virtual void write(const uint8_t* data, size_t len) = 0;

 protected:
  ~ByteSink() = default;
};

struct GimbalConfig {
  FaultMode fault_mode = FaultMode::Isolated;
  FaultConfig fault{};
  uint8_t feedback_version = 2;        // 1: the original's 21-byte frame; 2: ours
  uint16_t feedback_every_ticks = 10;  // 2 kHz / 10 = 200 Hz
  uint32_t nominal_tick_us = 500;      // used for the first tick
  float slew_rad_s[2] = {6.0f, 6.0f};
  float travel_min_rad[2] = {-1.0f, -50.0f};  // elevation, azimuth (shaft angles)
  float travel_max_rad[2] = {2.0f, 50.0f};
  bool notch_enabled = true;
  float notch_f0_hz = 4.85f;
  float notch_bandwidth_hz = 1.0f;
  // Elevation cascade.
  float el_angle_p = 20.0f;
  PidGains el_velocity{0.5f, 8.0f, 0.0f, 8.0f};  // I = 8 holds the camera; 8 V limit
  float el_velocity_limit_rad_s = 8.0f;
  // Azimuth, no cascade (angle PID -> voltage).
  PidGains az_angle{8.0f, 0.0f, 0.3f, 11.0f};
};

struct AxisMeasurement {
  float angle_rad;
  float vel_rad_s;
};

struct TickOutput {
  bool driven[2];       // false: the sketch disables that motor
  float vq_v[2];        // voltage command for a driven axis
  float target_rad[2];  // slew-limited target in use
  FaultEvent events[2];
  bool feedback_sent;
};

class GimbalCore {
 public:
  static constexpr int kEl = 0, kAz = 1;

  GimbalCore(const GimbalConfig& cfg, ByteSink& out);

  // Bytes from the ground (USB serial). Commands apply on the next tick.
  void on_rx(const uint8_t* data, size_t len);
  // One control tick at time now_us (micros(); wraps are handled).
  TickOutput tick(uint32_t now_us, const AxisMeasurement meas[2]);
  // A free-form text line from the sketch (calibration prints), "\r\n" added.
  void print_line(const char* s);

  const CommandParser& commands() const { return parser_; }
  const FaultMachine& faults() const { return faults_; }
  const GimbalConfig& config() const { return cfg_; }
  uint32_t ticks() const { return ticks_; }
  float commanded_target(int axis) const { return cmd_target_[axis]; }

 private:
  // The fault machine's lines onto the byte stream, each ending in "\r\n".
  class Lines final : public LineSink {
   public:
    explicit Lines(ByteSink& out) : out_(out) {}
    void line(const char* text, size_t len) override;

   private:
    ByteSink& out_;
  };

  void send_feedback(uint32_t now_us, const AxisMeasurement meas[2], const TickOutput& out);
  void restart_axis(int axis, float angle);

  GimbalConfig cfg_;
  ByteSink& out_;
  Lines lines_;
  CommandParser parser_;
  FaultMachine faults_;
  BiquadNotch notch_el_angle_, notch_el_vel_, notch_az_angle_;
  SlewLimiter slew_[2];
  Pid el_vel_pid_, az_pid_;
  float cmd_target_[2] = {0.0f, 0.0f};
  bool have_cmd_[2] = {false, false};  // a command arrived before the first tick
  bool started_ = false;
  uint32_t last_us_ = 0;
  uint32_t ticks_ = 0;
  uint16_t seq_ = 0;
  float last_vq_[2] = {0.0f, 0.0f};
};

}  // namespace gimbal
}  // namespace tfw
