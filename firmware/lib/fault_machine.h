// Per-axis three-tier fault state machine of the gimbal controller
// (docs/wire/gimbal-link.md: fault reporting). The reference semantics are the SPEC at the
// top of common/models/fault_machine.py (the gimbal simulator's model); this
// is the same machine, compared tick by tick and line by line with it in
// tests/test_firmware_host.py. In short, per axis and tick, after pushing
// (vel, angle, vq) into the axis's 8-sample dump ring:
//
//   RUNNING        |w| > 40: spike (SPIKE line + dump), > 10 spikes halts,
//                  else GLITCH_HOLD for 2 s; |w| > 15: arm the runaway
//                  watchdog on the first such tick, fire when >= 500 ms since
//                  arming and net travel > 1 rad (RUNAWAY line + dump), > 3
//                  runaways halts, else RUNAWAY_PAUSE for 2 s; else disarm.
//   GLITCH_HOLD    at each checkpoint (t >= hold_until): |w| < 3 recovers
//                  (holding the current angle); else >= 30 s since the hold
//                  began halts; else the hold is extended by 2 s.
//   RUNAWAY_PAUSE  t >= pause_until resumes (holding the current angle).
//   HALTED         permanent.
//   BoardHalt mode: a halt halts every other axis too ("board halted by"),
//   and an axis halted that way is not processed further in that tick.
//   Isolated mode: only the faulted axis halts.
//
// Time is the absolute tick time in integer microseconds (micros() on the
// board); differences are taken modulo 2^32, so the 71-minute wrap of
// micros() is harmless. A non-finite velocity compares false everywhere, as
// in the Python model: the gimbal core refuses to drive an axis whose
// reading is non-finite instead.
#pragma once

#include <cstddef>
#include <cstdint>

namespace tfw {
namespace gimbal {

enum class FaultState : uint8_t {
  Running = 0,       // axis driven
  GlitchHold = 1,    // tier 1
  RunawayPause = 2,  // tier 2
  Halted = 3,        // tier 3, until power cycle
};

enum class HaltReason : uint8_t {
  None = 0,
  Runaways = 1,    // more than max_runaways
  Spikes = 2,      // more than max_spikes
  GlitchHold = 3,  // a glitch hold reached 30 s
  OtherAxis = 4,   // BoardHalt mode: the other axis halted the board
};

// The most significant thing that happened to an axis in one tick.
enum class FaultEvent : uint8_t {
  None = 0,
  Spike = 1,
  GlitchRecovered = 2,
  GlitchExtended = 3,
  Runaway = 4,
  RunawayResumed = 5,
  Halted = 6,
};

// BoardHalt: our firmware built with GIMBAL_FAULT_ISOLATED=0 (a halt stops both axes).
// The original firmware's own fault logic is not here (it is not our firmware):
// common/models/fault_machine.py OriginalFaultMachine models it for the simulator.
enum class FaultMode : uint8_t { BoardHalt = 0, Isolated = 1 };

struct FaultConfig {
  float spike_rad_s = 40.0f;
  float runaway_rad_s = 15.0f;
  uint32_t runaway_time_us = 500000;
  float runaway_travel_rad = 1.0f;
  uint32_t hold_us = 2000000;
  float recover_rad_s = 3.0f;
  uint32_t pause_us = 2000000;
  uint8_t max_runaways = 3;
  uint16_t max_spikes = 10;
  uint32_t max_glitch_hold_us = 30000000;
};

// Receives the machine's text lines (no line ending).
class LineSink {
 public:
  virtual void line(const char* text, size_t len) = 0;

 protected:
  ~LineSink() = default;
};

class AxisFaultMachine {
 public:
  static constexpr size_t kDumpLen = 8;

  AxisFaultMachine(char label, const FaultConfig& cfg) : label_(label), cfg_(cfg) {}
  void reset();

  FaultState state() const { return state_; }
  bool driven() const { return state_ == FaultState::Running; }
  HaltReason halt_reason() const { return halt_reason_; }
  uint8_t runaways() const { return runaways_; }
  uint16_t spikes() const { return spikes_; }
  bool watchdog_armed() const { return armed_; }
  uint32_t since_us() const { return since_us_; }
  uint32_t until_us() const { return until_us_; }
  char label() const { return label_; }

 private:
  friend class FaultMachine;
  FaultEvent step(uint32_t t_us, float vel, float angle, LineSink* out, bool* halted_now);
  void push(float vel, float angle, float vq);
  void dump(LineSink* out) const;
  void halt(HaltReason why, const char* text, LineSink* out);

  char label_;
  FaultConfig cfg_;
  FaultState state_ = FaultState::Running;
  HaltReason halt_reason_ = HaltReason::None;
  uint8_t runaways_ = 0;
  uint16_t spikes_ = 0;
  bool armed_ = false;
  uint32_t arm_t_us_ = 0;
  float arm_angle_ = 0.0f;
  uint32_t since_us_ = 0;
  uint32_t until_us_ = 0;
  float ring_[kDumpLen][3] = {};
  size_t ring_head_ = 0;
  size_t ring_count_ = 0;
};

// Both axes (index 0 elevation 'E', 1 azimuth 'A').
class FaultMachine {
 public:
  explicit FaultMachine(FaultMode mode = FaultMode::Isolated,
                        const FaultConfig& cfg = FaultConfig())
      : mode_(mode), axes_{AxisFaultMachine('E', cfg), AxisFaultMachine('A', cfg)} {}
  void reset() {
    axes_[0].reset();
    axes_[1].reset();
  }
  FaultMode mode() const { return mode_; }

  // One tick at absolute time t_us. vq is only recorded for the dumps.
  // events[i] is the axis's event; lines (may be null) receives every
  // printed line in order.
  void step(uint32_t t_us, const float vel[2], const float angle[2], const float vq[2],
            FaultEvent events[2], LineSink* lines);

  const AxisFaultMachine& axis(int i) const { return axes_[i]; }

 private:
  FaultMode mode_;
  AxisFaultMachine axes_[2];
};

const char* fault_state_name(FaultState s);

}  // namespace gimbal
}  // namespace tfw
