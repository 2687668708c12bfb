// PI(D) controller with output clamp and conditional-integration anti-windup
// (the integrator does not grow while the output is saturated in the same
// direction). Backward-Euler integral; the derivative is taken on the
// measurement's rate, passed in, so a setpoint step causes no kick.
#pragma once

namespace tfw {

struct PidGains {
  float p = 0.0f;
  float i = 0.0f;
  float d = 0.0f;
  float limit = 0.0f;  // |output| <= limit; 0 = unlimited
};

class Pid {
 public:
  explicit Pid(const PidGains& g = PidGains()) : g_(g) {}
  void set_gains(const PidGains& g) { g_ = g; }
  const PidGains& gains() const { return g_; }
  void reset(float integral = 0.0f) { integral_ = integral; }
  float integral() const { return integral_; }

  // error = setpoint - measurement; measurement_rate = d(measurement)/dt.
  float step(float error, float measurement_rate, float dt_s) {
    const float unsat = g_.p * error + integral_ + g_.i * error * dt_s - g_.d * measurement_rate;
    float out = unsat;
    bool saturated = false;
    if (g_.limit > 0.0f) {
      if (out > g_.limit) {
        out = g_.limit;
        saturated = error > 0.0f;
      } else if (out < -g_.limit) {
        out = -g_.limit;
        saturated = error < 0.0f;
      }
    }
    if (!saturated) {
      integral_ += g_.i * error * dt_s;
      if (g_.limit > 0.0f) {  // the integral alone never exceeds the limit
        if (integral_ > g_.limit) integral_ = g_.limit;
        if (integral_ < -g_.limit) integral_ = -g_.limit;
      }
    }
    return out;
  }

 private:
  PidGains g_;
  float integral_ = 0.0f;
};

}  // namespace tfw
