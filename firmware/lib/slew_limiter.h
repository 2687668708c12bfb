// Rate limiter for a setpoint: the output moves towards the input by at most
// max_rate * dt per step. The gimbal firmware runs one per axis between the
// parsed command and the control loop, so a large command step (a reconnect,
// a resume after a fault, a bad ground) becomes a ramp. reset() puts the
// output at a value without a ramp (the current shaft angle on re-enable).
#pragma once

#include <cmath>

namespace tfw {

class SlewLimiter {
 public:
  explicit SlewLimiter(float max_rate_per_s = 6.0f) : max_rate_(max_rate_per_s) {}

  void set_max_rate(float r) { max_rate_ = r > 0.0f ? r : 0.0f; }
  float max_rate() const { return max_rate_; }
  void reset(float value) {
    value_ = value;
    primed_ = true;
  }
  bool primed() const { return primed_; }
  float value() const { return value_; }
  // True when the last step could not reach its input.
  bool limited() const { return limited_; }

  float step(float target, float dt_s) {
    if (!std::isfinite(target)) return value_;  // never follow a non-finite input
    if (!primed_) {
      reset(target);
      limited_ = false;
      return value_;
    }
    const float max_step = max_rate_ * (dt_s > 0.0f ? dt_s : 0.0f);
    const float d = target - value_;
    if (d > max_step) {
      value_ += max_step;
      limited_ = true;
    } else if (d < -max_step) {
      value_ -= max_step;
      limited_ = true;
    } else {
      value_ = target;
      limited_ = false;
    }
    return value_;
  }

 private:
  float max_rate_;
  float value_ = 0.0f;
  bool primed_ = false;
  bool limited_ = false;
};

}  // namespace tfw
