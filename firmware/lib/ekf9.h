// Airborne 9-state EKF, NED frame: position (m), velocity (m/s) and
// accelerometer bias (body frame, m/s^2).
//
//   predict   at the IMU rate from the accelerometer's specific force f_b
//             (body FRD axes, m/s^2) and the attitude quaternion q (body ->
//             NED): a_ned = R(q) (f_b - b) + [0, 0, g]. The attitude is an
//             input, not a state (the IMU's DMP estimates it), so the filter
//             is a linear time-varying Kalman filter in these 9 states.
//   GPS       position + velocity (NED, m and m/s, from the exact WGS-84
//             conversion in geodesy.h), R_pos = hAcc^2 horizontally and
//             vertical_factor (4) x that vertically; R_vel = sAcc^2 (or the
//             default). Before the update two gates on the position
//             innovation: the original's 15 m spike gate (Euclidean, against
//             the prediction) and a Mahalanobis gate on the 3x3 innovation
//             covariance (d^2 > 14.16 rejects: 3-sigma equivalent, 3 dof).
//             After reinit_after_rejects consecutive rejections the filter
//             re-initialises position and velocity from the fix, so a
//             filter that has diverged cannot lock itself out.
//   baro      scalar update on down position: z_down = ref - baro_alt, the
//             reference (baro altitude + GPS down) set at the first sample
//             after initialisation, then a running mean over the GPS fixes
//             that turns into an exponential average (time constant
//             baro_ref_tau_s), so neither one noisy fix nor weather drift
//             sets the offset for good; 5-sigma gate.
//
// Defaults are the original's: Q_accel 0.03 m^2/s^3, Q_bias 1e-3 m^2/s^5,
// R_pos 4 m^2, R_vel 0.04 (m/s)^2, R_baro 0.05 m^2. No dynamic memory.
#pragma once

#include <cstdint>

namespace tfw {
namespace ekf {

struct Config {
  double q_accel_m2_s3 = 0.03;
  double q_bias_m2_s5 = 1e-3;
  double r_pos_m2 = 4.0;       // horizontal, used when no hAcc is given
  double r_vel_m2_s2 = 0.04;   // used when no sAcc is given
  double r_baro_m2 = 0.05;
  double vertical_factor = 4.0;
  double spike_gate_m = 15.0;
  double mahalanobis_gate = 14.16;
  uint16_t reinit_after_rejects = 10;
  double baro_gate_sigma = 5.0;
  double init_bias_var_m2_s4 = 0.04;  // (0.2 m/s^2)^2
  double gravity_mps2 = 9.80665;
  double baro_ref_tau_s = 100.0;
  double max_dt_s = 0.5;  // a longer predict step is refused
};

enum class GpsResult : uint8_t {
  Initialised = 0,
  Accepted = 1,
  RejectedSpike = 2,
  RejectedMahalanobis = 3,
  Reinitialised = 4,
  RejectedInvalid = 5,  // non-finite input
};

enum class BaroResult : uint8_t {
  NotInitialised = 0,  // the filter has no GPS fix yet
  Referenced = 1,      // first sample: sets the reference, no update
  Accepted = 2,
  Rejected = 3,
  RejectedInvalid = 4,
};

struct Stats {
  uint32_t predicts = 0;
  uint32_t predicts_refused = 0;
  uint32_t gps_accepted = 0;
  uint32_t gps_rejected_spike = 0;
  uint32_t gps_rejected_mahalanobis = 0;
  uint32_t gps_reinit = 0;
  uint32_t baro_accepted = 0;
  uint32_t baro_rejected = 0;
};

class Ekf9 {
 public:
  static constexpr int kN = 9;
  enum Index : int { PN = 0, PE, PD, VN, VE, VD, BX, BY, BZ };

  explicit Ekf9(const Config& cfg = Config()) : cfg_(cfg) { reset(); }
  void reset();
  void set_config(const Config& cfg) { cfg_ = cfg; }
  const Config& config() const { return cfg_; }
  bool initialised() const { return initialised_; }

  // q_wxyz: body -> NED attitude (normalised here); f_body: specific force in
  // body axes, m/s^2. Returns false (state untouched) before initialisation
  // or for a non-finite input / dt outside (0, max_dt_s].
  bool predict(const double q_wxyz[4], const double f_body[3], double dt_s);

  // h_acc_m / s_acc_mps <= 0 (or non-finite) selects the default R.
  GpsResult update_gps(const double pos_ned[3], const double vel_ned[3], double h_acc_m,
                       double s_acc_mps);

  // Barometric altitude, m (any datum: only its changes are used).
  BaroResult update_baro(double baro_alt_m);

  const double* x() const { return x_; }
  double P(int i, int j) const { return P_[i][j]; }
  const Stats& stats() const { return stats_; }
  double last_mahalanobis2() const { return last_d2_; }
  double last_innovation_m() const { return last_innov_m_; }
  double baro_reference_m() const { return baro_ref_; }

 private:
  void scalar_update(int i, double z, double r);
  void init_from_fix(const double pos[3], const double vel[3], double r_h, double r_d,
                     double r_v, bool keep_bias);
  void symmetrise();

  Config cfg_;
  double x_[kN];
  double P_[kN][kN];
  bool initialised_ = false;
  uint16_t consecutive_rejects_ = 0;
  double last_d2_ = 0.0;
  double last_innov_m_ = 0.0;
  bool baro_ref_set_ = false;
  bool have_baro_ = false;
  double baro_ref_ = 0.0;
  uint32_t baro_ref_count_ = 0;
  double last_baro_alt_ = 0.0;
  double t_since_gps_s_ = 0.0;
  Stats stats_{};
};

}  // namespace ekf
}  // namespace tfw
