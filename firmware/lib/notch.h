// Second-order IIR notch (biquad, RBJ audio-EQ-cookbook design), transposed
// direct form II in double precision: at fs = 2 kHz and f0 = 4.85 Hz the
// poles sit within 0.2 % of the unit circle, where single-precision
// coefficients would move the notch. The Teensy 4's Cortex-M7 has a
// double-precision FPU.
//
// Defaults: f0 = 4.85 Hz (the measured 4.9 Hz elevation resonance; the
// original's 4.8-4.9 Hz), -3 dB bandwidth 1 Hz, fs = 2 kHz (the FOC loop).
#pragma once

namespace tfw {

class BiquadNotch {
 public:
  static constexpr double kDefaultF0Hz = 4.85;
  static constexpr double kDefaultBandwidthHz = 1.0;
  static constexpr double kDefaultSampleHz = 2000.0;

  BiquadNotch() { configure(kDefaultF0Hz, kDefaultBandwidthHz, kDefaultSampleHz); }
  BiquadNotch(double f0_hz, double bandwidth_hz, double fs_hz) {
    configure(f0_hz, bandwidth_hz, fs_hz);
  }

  // Returns false (and becomes a pass-through) for parameters that cannot
  // make a stable notch: f0 <= 0, f0 >= fs/2, bandwidth <= 0.
  bool configure(double f0_hz, double bandwidth_hz, double fs_hz);

  // Start from a steady input `x` (no transient when the first sample is far from 0).
  void reset(double x = 0.0);
  // A non-finite x is returned as is and un-primes the filter: the next
  // finite sample restarts it from steady state (no NaN kept in the state).
  double step(double x);
  bool primed() const { return primed_; }

  // |H(e^jw)| at frequency f (Hz), for tests and for the README's figures.
  double magnitude_at(double f_hz) const;

  double b0() const { return b0_; }
  double b1() const { return b1_; }
  double b2() const { return b2_; }
  double a1() const { return a1_; }
  double a2() const { return a2_; }

 private:
  double b0_ = 1, b1_ = 0, b2_ = 0, a1_ = 0, a2_ = 0;  // normalised, a0 = 1
  double fs_hz_ = kDefaultSampleHz;
  double z1_ = 0, z2_ = 0;
  bool primed_ = false;
};

}  // namespace tfw
