#include "fault_machine.h"

#include <cmath>

#include "text_out.h"

namespace tfw {
namespace gimbal {

namespace {

inline bool reached(uint32_t t, uint32_t deadline) {
  return static_cast<int32_t>(t - deadline) >= 0;  // t >= deadline, modulo 2^32
}

void emit(LineSink* out, const TextLine& t) {
  if (out != nullptr) out->line(t.data(), t.size());
}

}  // namespace

void AxisFaultMachine::reset() {
  state_ = FaultState::Running;
  halt_reason_ = HaltReason::None;
  runaways_ = 0;
  spikes_ = 0;
  armed_ = false;
  arm_t_us_ = 0;
  arm_angle_ = 0.0f;
  since_us_ = until_us_ = 0;
  ring_head_ = ring_count_ = 0;
}

void AxisFaultMachine::push(float vel, float angle, float vq) {
  ring_[ring_head_][0] = vel;
  ring_[ring_head_][1] = angle;
  ring_[ring_head_][2] = vq;
  ring_head_ = (ring_head_ + 1) % kDumpLen;
  if (ring_count_ < kDumpLen) ++ring_count_;
}

void AxisFaultMachine::dump(LineSink* out) const {
  TextLine t;
  t.str("=FAULT DUMP [").ch(label_).str("]: vel\tangle\tVq");
  emit(out, t);
  for (size_t k = 0; k < ring_count_; ++k) {
    const float* s = ring_[(ring_head_ + kDumpLen - ring_count_ + k) % kDumpLen];
    t.clear();
    t.fixed(s[0], 3).ch('\t').fixed(s[1], 4).ch('\t').fixed(s[2], 3);
    emit(out, t);
  }
}

void AxisFaultMachine::halt(HaltReason why, const char* text, LineSink* out) {
  state_ = FaultState::Halted;
  halt_reason_ = why;
  armed_ = false;
  TextLine t;
  t.str("HALT [").ch(label_).str("]: ").str(text);
  emit(out, t);
}

FaultEvent AxisFaultMachine::step(uint32_t t, float vel, float angle, LineSink* out,
                                  bool* halted_now) {
  *halted_now = false;
  const float av = std::fabs(vel);  // NaN: every comparison below is false
  TextLine line;
  switch (state_) {
    case FaultState::Halted:
      return FaultEvent::None;

    case FaultState::Running:
      if (av > cfg_.spike_rad_s) {
        if (spikes_ < 0xFFFF) ++spikes_;
        line.str("SPIKE [").ch(label_).str("] #").u32(spikes_);
        emit(out, line);
        dump(out);
        armed_ = false;
        if (spikes_ > cfg_.max_spikes) {
          line.clear();
          line.str("spikes > ").u32(cfg_.max_spikes);
          halt(HaltReason::Spikes, line.data(), out);
          *halted_now = true;
          return FaultEvent::Halted;
        }
        state_ = FaultState::GlitchHold;
        since_us_ = t;
        until_us_ = t + cfg_.hold_us;
        return FaultEvent::Spike;
      }
      if (av > cfg_.runaway_rad_s) {
        if (!armed_) {
          armed_ = true;
          arm_t_us_ = t;
          arm_angle_ = angle;
        } else if (static_cast<uint32_t>(t - arm_t_us_) >= cfg_.runaway_time_us &&
                   std::fabs(static_cast<double>(angle) - static_cast<double>(arm_angle_)) >
                       static_cast<double>(cfg_.runaway_travel_rad)) {  // in double, as the model
          if (runaways_ < 0xFF) ++runaways_;
          line.str("RUNAWAY [").ch(label_).str("] #").u32(runaways_);
          emit(out, line);
          dump(out);
          armed_ = false;
          if (runaways_ > cfg_.max_runaways) {
            line.clear();
            line.str("runaways > ").u32(cfg_.max_runaways);
            halt(HaltReason::Runaways, line.data(), out);
            *halted_now = true;
            return FaultEvent::Halted;
          }
          state_ = FaultState::RunawayPause;
          since_us_ = t;
          until_us_ = t + cfg_.pause_us;
          return FaultEvent::Runaway;
        }
        return FaultEvent::None;
      }
      armed_ = false;
      return FaultEvent::None;

    case FaultState::GlitchHold:
      if (!reached(t, until_us_)) return FaultEvent::None;
      if (av < cfg_.recover_rad_s) {
        state_ = FaultState::Running;
        line.str("GLITCH [").ch(label_).str("]: recovered after ")
            .u32(static_cast<uint32_t>(t - since_us_) / 1000u).str("ms");
        emit(out, line);
        return FaultEvent::GlitchRecovered;
      }
      if (static_cast<uint32_t>(t - since_us_) >= cfg_.max_glitch_hold_us) {
        line.str("glitch hold > ").u32(cfg_.max_glitch_hold_us / 1000000u).ch('s');
        halt(HaltReason::GlitchHold, line.data(), out);
        *halted_now = true;
        return FaultEvent::Halted;
      }
      until_us_ += cfg_.hold_us;
      line.str("GLITCH [").ch(label_).str("]: hold extended, vel ").fixed(vel, 3);
      emit(out, line);
      return FaultEvent::GlitchExtended;

    case FaultState::RunawayPause:
      if (!reached(t, until_us_)) return FaultEvent::None;
      state_ = FaultState::Running;
      armed_ = false;
      line.str("RUNAWAY [").ch(label_).str("]: resumed after ")
          .u32(static_cast<uint32_t>(t - since_us_) / 1000u).str("ms");
      emit(out, line);
      return FaultEvent::RunawayResumed;
  }
  return FaultEvent::None;
}

void FaultMachine::step(uint32_t t_us, const float vel[2], const float angle[2],
                        const float vq[2], FaultEvent ev[2], LineSink* lines) {
  ev[0] = ev[1] = FaultEvent::None;
  for (int i = 0; i < 2; ++i) {
    AxisFaultMachine& ax = axes_[i];
    if (ax.state_ == FaultState::Halted) continue;
    ax.push(vel[i], angle[i], vq[i]);
    bool halted_now = false;
    ev[i] = ax.step(t_us, vel[i], angle[i], lines, &halted_now);
    if (halted_now && mode_ == FaultMode::BoardHalt) {
      for (int j = 0; j < 2; ++j) {
        AxisFaultMachine& other = axes_[j];
        if (j == i || other.state_ == FaultState::Halted) continue;
        TextLine t;
        t.str("board halted by [").ch(ax.label_).ch(']');
        other.halt(HaltReason::OtherAxis, t.data(), lines);
        ev[j] = FaultEvent::Halted;
      }
    }
  }
}

const char* fault_state_name(FaultState s) {
  switch (s) {
    case FaultState::Running: return "running";
    case FaultState::GlitchHold: return "glitch_hold";
    case FaultState::RunawayPause: return "runaway_pause";
    case FaultState::Halted: return "halted";
  }
  return "?";
}

}  // namespace gimbal
}  // namespace tfw
