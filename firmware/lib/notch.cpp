#include "notch.h"

#include <cmath>

namespace tfw {

namespace {
constexpr double kPi = 3.14159265358979323846;
}

bool BiquadNotch::configure(double f0_hz, double bandwidth_hz, double fs_hz) {
  primed_ = false;
  z1_ = z2_ = 0.0;
  fs_hz_ = fs_hz > 0.0 ? fs_hz : kDefaultSampleHz;
  if (!(f0_hz > 0.0) || !(fs_hz > 0.0) || !(f0_hz < 0.5 * fs_hz) || !(bandwidth_hz > 0.0)) {
    b0_ = 1.0;
    b1_ = b2_ = a1_ = a2_ = 0.0;
    return false;
  }
  const double w0 = 2.0 * kPi * f0_hz / fs_hz;
  const double q = f0_hz / bandwidth_hz;
  const double alpha = std::sin(w0) / (2.0 * q);
  const double c = std::cos(w0);
  const double a0 = 1.0 + alpha;
  b0_ = 1.0 / a0;
  b1_ = -2.0 * c / a0;
  b2_ = 1.0 / a0;
  a1_ = -2.0 * c / a0;
  a2_ = (1.0 - alpha) / a0;
  return true;
}

void BiquadNotch::reset(double x) {
  // Steady state of the transposed DF-II for a constant input x (DC gain is 1):
  // y = x, z1 = b1 x - a1 y + z2, z2 = b2 x - a2 y.
  z2_ = (b2_ - a2_) * x;
  z1_ = (b1_ - a1_) * x + z2_;
  primed_ = true;
}

double BiquadNotch::step(double x) {
  if (!std::isfinite(x)) {
    // A non-finite reading would stay in z1/z2 for good (every later output
    // NaN): pass it through, and restart from steady state at the next
    // finite sample.
    primed_ = false;
    return x;
  }
  if (!primed_) reset(x);
  const double y = b0_ * x + z1_;
  z1_ = b1_ * x - a1_ * y + z2_;
  z2_ = b2_ * x - a2_ * y;
  return y;
}

double BiquadNotch::magnitude_at(double f_hz) const {
  const double w = 2.0 * kPi * f_hz / fs_hz_;
  // H = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2), z = e^{jw}
  const double c1 = std::cos(w), s1 = std::sin(w), c2 = std::cos(2 * w), s2 = std::sin(2 * w);
  const double nr = b0_ + b1_ * c1 + b2_ * c2, ni = -(b1_ * s1 + b2_ * s2);
  const double dr = 1.0 + a1_ * c1 + a2_ * c2, di = -(a1_ * s1 + a2_ * s2);
  return std::sqrt((nr * nr + ni * ni) / (dr * dr + di * di));
}

}  // namespace tfw
