#include "gimbal_core.h"

#include <cmath>

namespace tfw {
namespace gimbal {

namespace {

float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

}  // namespace

GimbalCore::GimbalCore(const GimbalConfig& cfg, ByteSink& out)
    : cfg_(cfg),
      out_(out),
      lines_(out),
      faults_(cfg.fault_mode, cfg.fault),
      notch_el_angle_(cfg.notch_f0_hz, cfg.notch_bandwidth_hz, 1e6 / cfg.nominal_tick_us),
      notch_el_vel_(cfg.notch_f0_hz, cfg.notch_bandwidth_hz, 1e6 / cfg.nominal_tick_us),
      notch_az_angle_(cfg.notch_f0_hz, cfg.notch_bandwidth_hz, 1e6 / cfg.nominal_tick_us),
      slew_{SlewLimiter(cfg.slew_rad_s[0]), SlewLimiter(cfg.slew_rad_s[1])},
      el_vel_pid_(cfg.el_velocity),
      az_pid_(cfg.az_angle) {
  if (cfg_.feedback_every_ticks == 0) cfg_.feedback_every_ticks = 1;
}

void GimbalCore::on_rx(const uint8_t* data, size_t len) {
  for (size_t i = 0; i < len; ++i) {
    Command c{Axis::Elevation, 0.0};
    if (parser_.feed(data[i], &c)) {
      const int a = c.axis == Axis::Elevation ? kEl : kAz;
      cmd_target_[a] = clampf(static_cast<float>(c.angle_rad), cfg_.travel_min_rad[a],
                              cfg_.travel_max_rad[a]);
      have_cmd_[a] = true;
    }
  }
}

void GimbalCore::print_line(const char* s) {
  TextLine t;
  t.str(s).endl();
  out_.write(reinterpret_cast<const uint8_t*>(t.data()), t.size());
}

void GimbalCore::restart_axis(int a, float angle) {
  const float hold = std::isfinite(angle) ? angle : 0.0f;
  cmd_target_[a] = clampf(hold, cfg_.travel_min_rad[a], cfg_.travel_max_rad[a]);
  slew_[a].reset(cmd_target_[a]);
  if (a == kEl) {
    el_vel_pid_.reset();
  } else {
    az_pid_.reset();
  }
}

void GimbalCore::Lines::line(const char* text, size_t len) {
  out_.write(reinterpret_cast<const uint8_t*>(text), len);
  out_.write(reinterpret_cast<const uint8_t*>("\r\n"), 2);
}

TickOutput GimbalCore::tick(uint32_t now_us, const AxisMeasurement meas[2]) {
  TickOutput out{};
  uint32_t dt_us = cfg_.nominal_tick_us;
  if (started_) dt_us = now_us - last_us_;  // unsigned: wrap-safe
  last_us_ = now_us;
  const float dt_s = static_cast<float>(dt_us) * 1e-6f;
  if (!started_) {
    // Hold where the shaft is, unless a command arrived before the first tick.
    started_ = true;
    for (int a = 0; a < 2; ++a) {
      const float keep = cmd_target_[a];
      restart_axis(a, meas[a].angle_rad);
      if (have_cmd_[a]) cmd_target_[a] = keep;
    }
  }

  // 1. Faults on the raw measurements.
  const float vel[2] = {meas[kEl].vel_rad_s, meas[kAz].vel_rad_s};
  const float ang[2] = {meas[kEl].angle_rad, meas[kAz].angle_rad};
  faults_.step(now_us, vel, ang, last_vq_, out.events, &lines_);
  for (int a = 0; a < 2; ++a) {
    if (out.events[a] == FaultEvent::GlitchRecovered ||
        out.events[a] == FaultEvent::RunawayResumed) {
      restart_axis(a, ang[a]);
    }
  }

  // 2. Notches (always stepped so they stay primed through a hold).
  float el_angle = ang[kEl], el_vel = vel[kEl], az_angle = ang[kAz];
  if (cfg_.notch_enabled) {
    el_angle = static_cast<float>(notch_el_angle_.step(ang[kEl]));
    el_vel = static_cast<float>(notch_el_vel_.step(vel[kEl]));
    az_angle = static_cast<float>(notch_az_angle_.step(ang[kAz]));
  }

  // 3-4. Targets and control laws.
  for (int a = 0; a < 2; ++a) {
    out.driven[a] = faults_.axis(a).driven() && std::isfinite(ang[a]) && std::isfinite(vel[a]);
    out.target_rad[a] = slew_[a].step(cmd_target_[a], dt_s);
    out.vq_v[a] = 0.0f;
  }
  if (out.driven[kEl]) {
    float vsp = cfg_.el_angle_p * (out.target_rad[kEl] - el_angle);
    vsp = clampf(vsp, -cfg_.el_velocity_limit_rad_s, cfg_.el_velocity_limit_rad_s);
    out.vq_v[kEl] = el_vel_pid_.step(vsp - el_vel, 0.0f, dt_s);
  }
  if (out.driven[kAz]) {
    out.vq_v[kAz] = az_pid_.step(out.target_rad[kAz] - az_angle, vel[kAz], dt_s);
  }
  last_vq_[kEl] = out.vq_v[kEl];
  last_vq_[kAz] = out.vq_v[kAz];

  // 5. Feedback.
  ++ticks_;
  out.feedback_sent = false;
  if (ticks_ % cfg_.feedback_every_ticks == 0) {
    send_feedback(now_us, meas, out);
    out.feedback_sent = true;
  }
  return out;
}

void GimbalCore::send_feedback(uint32_t now_us, const AxisMeasurement meas[2],
                               const TickOutput& o) {
  uint8_t buf[kFeedbackV2Size];
  size_t n = 0;
  if (cfg_.feedback_version == 1) {
    n = encode_feedback_v1(now_us, meas[kEl].angle_rad, meas[kAz].angle_rad, o.vq_v[kEl],
                           o.vq_v[kAz], buf, sizeof buf);
  } else {
    FeedbackV2Body b{};
    b.seq = seq_++;
    b.timestamp_us = now_us;
    b.el_rad = meas[kEl].angle_rad;
    b.az_rad = meas[kAz].angle_rad;
    b.el_vel_rad_s = meas[kEl].vel_rad_s;
    b.az_vel_rad_s = meas[kAz].vel_rad_s;
    b.vq_el_v = o.vq_v[kEl];
    b.vq_az_v = o.vq_v[kAz];
    b.el_target_rad = o.target_rad[kEl];
    b.az_target_rad = o.target_rad[kAz];
    const AxisFaultMachine& e = faults_.axis(kEl);
    const AxisFaultMachine& z = faults_.axis(kAz);
    b.el_state = static_cast<uint8_t>(e.state());
    b.az_state = static_cast<uint8_t>(z.state());
    b.el_halt_reason = static_cast<uint8_t>(e.halt_reason());
    b.az_halt_reason = static_cast<uint8_t>(z.halt_reason());
    b.el_runaways = e.runaways();
    b.az_runaways = z.runaways();
    b.el_spikes = e.spikes();
    b.az_spikes = z.spikes();
    b.cmd_ok = static_cast<uint16_t>(parser_.stats().lines_ok);
    b.cmd_rejected = static_cast<uint16_t>(parser_.stats().rejected());
    b.flags = static_cast<uint8_t>((o.driven[kEl] ? kFeedbackFlagElDriven : 0) |
                                   (o.driven[kAz] ? kFeedbackFlagAzDriven : 0) |
                                   (faults_.mode() == FaultMode::Isolated ? kFeedbackFlagIsolated : 0));
    n = encode_feedback_v2(b, buf, sizeof buf);
  }
  out_.write(buf, n);
}

}  // namespace gimbal
}  // namespace tfw
