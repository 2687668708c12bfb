#include "ekf9.h"

#include <cmath>

namespace tfw {
namespace ekf {

namespace {

inline bool finite3(const double v[3]) {
  return std::isfinite(v[0]) && std::isfinite(v[1]) && std::isfinite(v[2]);
}

// Rotation matrix body -> NED of a unit quaternion (Hamilton, w first).
void quat_to_rot(const double q[4], double R[3][3]) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  R[0][0] = 1 - 2 * (y * y + z * z);
  R[0][1] = 2 * (x * y - w * z);
  R[0][2] = 2 * (x * z + w * y);
  R[1][0] = 2 * (x * y + w * z);
  R[1][1] = 1 - 2 * (x * x + z * z);
  R[1][2] = 2 * (y * z - w * x);
  R[2][0] = 2 * (x * z - w * y);
  R[2][1] = 2 * (y * z + w * x);
  R[2][2] = 1 - 2 * (x * x + y * y);
}

// Cholesky solve of a 3x3 SPD system: d2 = y^T S^-1 y. False if S is not SPD.
bool mahalanobis3(const double S[3][3], const double y[3], double* d2) {
  double L[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j <= i; ++j) {
      double s = S[i][j];
      for (int k = 0; k < j; ++k) s -= L[i][k] * L[j][k];
      if (i == j) {
        if (!(s > 0.0)) return false;
        L[i][i] = std::sqrt(s);
      } else {
        L[i][j] = s / L[j][j];
      }
    }
  }
  double u[3];  // L u = y
  for (int i = 0; i < 3; ++i) {
    double s = y[i];
    for (int k = 0; k < i; ++k) s -= L[i][k] * u[k];
    u[i] = s / L[i][i];
  }
  *d2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
  return true;
}

}  // namespace

void Ekf9::reset() {
  for (int i = 0; i < kN; ++i) {
    x_[i] = 0.0;
    for (int j = 0; j < kN; ++j) P_[i][j] = 0.0;
  }
  initialised_ = false;
  consecutive_rejects_ = 0;
  last_d2_ = 0.0;
  last_innov_m_ = 0.0;
  baro_ref_set_ = false;
  have_baro_ = false;
  baro_ref_ = 0.0;
  baro_ref_count_ = 0;
  last_baro_alt_ = 0.0;
  t_since_gps_s_ = 0.0;
  stats_ = Stats{};
}

void Ekf9::symmetrise() {
  for (int i = 0; i < kN; ++i) {
    for (int j = i + 1; j < kN; ++j) {
      const double m = 0.5 * (P_[i][j] + P_[j][i]);
      P_[i][j] = P_[j][i] = m;
    }
    if (P_[i][i] < 1e-12) P_[i][i] = 1e-12;
  }
}

bool Ekf9::predict(const double q_wxyz[4], const double f_body[3], double dt) {
  if (!initialised_) return false;
  const double qn = std::sqrt(q_wxyz[0] * q_wxyz[0] + q_wxyz[1] * q_wxyz[1] +
                              q_wxyz[2] * q_wxyz[2] + q_wxyz[3] * q_wxyz[3]);
  if (!std::isfinite(dt) || !(dt > 0.0) || dt > cfg_.max_dt_s || !finite3(f_body) ||
      !std::isfinite(qn) || qn < 1e-6) {
    ++stats_.predicts_refused;
    return false;
  }
  const double q[4] = {q_wxyz[0] / qn, q_wxyz[1] / qn, q_wxyz[2] / qn, q_wxyz[3] / qn};
  double R[3][3];
  quat_to_rot(q, R);

  // Acceleration in NED from the bias-corrected specific force plus gravity.
  const double fc[3] = {f_body[0] - x_[BX], f_body[1] - x_[BY], f_body[2] - x_[BZ]};
  double a[3];
  for (int i = 0; i < 3; ++i) a[i] = R[i][0] * fc[0] + R[i][1] * fc[1] + R[i][2] * fc[2];
  a[2] += cfg_.gravity_mps2;

  const double dt2 = dt * dt;
  for (int i = 0; i < 3; ++i) {
    x_[PN + i] += x_[VN + i] * dt + 0.5 * a[i] * dt2;
    x_[VN + i] += a[i] * dt;
  }

  // F = [[I, I dt, -R dt^2/2], [0, I, -R dt], [0, 0, I]]; P = F P F^T + Q.
  double F[kN][kN];
  for (int i = 0; i < kN; ++i)
    for (int j = 0; j < kN; ++j) F[i][j] = (i == j) ? 1.0 : 0.0;
  for (int i = 0; i < 3; ++i) {
    F[PN + i][VN + i] = dt;
    for (int j = 0; j < 3; ++j) {
      F[PN + i][BX + j] = -0.5 * R[i][j] * dt2;
      F[VN + i][BX + j] = -R[i][j] * dt;
    }
  }
  double FP[kN][kN];
  for (int i = 0; i < kN; ++i) {
    for (int j = 0; j < kN; ++j) {
      double s = 0.0;
      for (int k = 0; k < kN; ++k) s += F[i][k] * P_[k][j];
      FP[i][j] = s;
    }
  }
  for (int i = 0; i < kN; ++i) {
    for (int j = i; j < kN; ++j) {
      double s = 0.0;
      for (int k = 0; k < kN; ++k) s += FP[i][k] * F[j][k];
      P_[i][j] = P_[j][i] = s;
    }
  }
  // Q: white acceleration noise into (p, v), random-walk bias.
  const double qa = cfg_.q_accel_m2_s3, qb = cfg_.q_bias_m2_s5;
  for (int i = 0; i < 3; ++i) {
    P_[PN + i][PN + i] += qa * dt2 * dt / 3.0;
    P_[PN + i][VN + i] += qa * dt2 / 2.0;
    P_[VN + i][PN + i] += qa * dt2 / 2.0;
    P_[VN + i][VN + i] += qa * dt;
    P_[BX + i][BX + i] += qb * dt;
  }
  symmetrise();
  t_since_gps_s_ += dt;
  ++stats_.predicts;
  return true;
}

void Ekf9::scalar_update(int i, double z, double r) {
  double c[kN];
  for (int k = 0; k < kN; ++k) c[k] = P_[k][i];
  const double s = P_[i][i] + r;
  if (!(s > 0.0)) return;
  const double y = z - x_[i];
  for (int k = 0; k < kN; ++k) x_[k] += c[k] / s * y;
  // (I - K h) P (I - K h)^T + K r K^T with h = e_i and K = c / s reduces to
  // P - c c^T / s: a symmetric rank-1 downdate.
  for (int j = 0; j < kN; ++j)
    for (int k = 0; k < kN; ++k) P_[j][k] -= c[j] * c[k] / s;
  symmetrise();
}

void Ekf9::init_from_fix(const double pos[3], const double vel[3], double r_h, double r_d,
                         double r_v, bool keep_bias) {
  for (int i = 0; i < 6; ++i)
    for (int j = 0; j < kN; ++j) P_[i][j] = P_[j][i] = 0.0;
  for (int i = 0; i < 3; ++i) {
    x_[PN + i] = pos[i];
    x_[VN + i] = vel[i];
    P_[VN + i][VN + i] = r_v;
  }
  P_[PN][PN] = r_h;
  P_[PE][PE] = r_h;
  P_[PD][PD] = r_d;
  if (!keep_bias) {
    for (int i = 0; i < 3; ++i) {
      x_[BX + i] = 0.0;
      for (int j = 0; j < kN; ++j) P_[BX + i][j] = P_[j][BX + i] = 0.0;
      P_[BX + i][BX + i] = cfg_.init_bias_var_m2_s4;
    }
  }
  consecutive_rejects_ = 0;
  initialised_ = true;
}

GpsResult Ekf9::update_gps(const double pos[3], const double vel[3], double h_acc_m,
                           double s_acc_mps) {
  if (!finite3(pos) || !finite3(vel)) return GpsResult::RejectedInvalid;
  const double r_h = (std::isfinite(h_acc_m) && h_acc_m > 0.0)
                         ? (h_acc_m * h_acc_m > 1e-4 ? h_acc_m * h_acc_m : 1e-4)
                         : cfg_.r_pos_m2;
  const double r_d = cfg_.vertical_factor * r_h;
  const double r_v = (std::isfinite(s_acc_mps) && s_acc_mps > 0.0)
                         ? (s_acc_mps * s_acc_mps > 1e-6 ? s_acc_mps * s_acc_mps : 1e-6)
                         : cfg_.r_vel_m2_s2;
  const double dt_gps = t_since_gps_s_;
  t_since_gps_s_ = 0.0;
  if (!initialised_) {
    init_from_fix(pos, vel, r_h, r_d, r_v, false);
    last_d2_ = 0.0;
    last_innov_m_ = 0.0;
    return GpsResult::Initialised;
  }

  const double y[3] = {pos[0] - x_[PN], pos[1] - x_[PE], pos[2] - x_[PD]};
  last_innov_m_ = std::sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2]);
  double S[3][3];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) S[i][j] = P_[PN + i][PN + j];
  S[0][0] += r_h;
  S[1][1] += r_h;
  S[2][2] += r_d;
  double d2 = 0.0;
  if (!mahalanobis3(S, y, &d2)) d2 = 1e300;
  last_d2_ = d2;

  GpsResult rejected = GpsResult::Accepted;
  if (last_innov_m_ > cfg_.spike_gate_m) {
    rejected = GpsResult::RejectedSpike;
  } else if (d2 > cfg_.mahalanobis_gate) {
    rejected = GpsResult::RejectedMahalanobis;
  }
  if (rejected != GpsResult::Accepted) {
    if (rejected == GpsResult::RejectedSpike) {
      ++stats_.gps_rejected_spike;
    } else {
      ++stats_.gps_rejected_mahalanobis;
    }
    ++consecutive_rejects_;
    if (cfg_.reinit_after_rejects > 0 && consecutive_rejects_ >= cfg_.reinit_after_rejects) {
      init_from_fix(pos, vel, r_h, r_d, r_v, true);
      ++stats_.gps_reinit;
      return GpsResult::Reinitialised;
    }
    return rejected;
  }
  consecutive_rejects_ = 0;
  scalar_update(PN, pos[0], r_h);
  scalar_update(PE, pos[1], r_h);
  scalar_update(PD, pos[2], r_d);
  scalar_update(VN, vel[0], r_v);
  scalar_update(VE, vel[1], r_v);
  scalar_update(VD, vel[2], r_v);
  ++stats_.gps_accepted;

  // Re-reference the barometer to GPS height (complementary filter): ref =
  // baro_alt + GPS down, a running mean over the fixes so far (so one noisy
  // first fix does not set the offset for good) that becomes an exponential
  // average with time constant baro_ref_tau_s once that much time is covered.
  if (baro_ref_set_ && have_baro_ && cfg_.baro_ref_tau_s > 0.0) {
    ++baro_ref_count_;
    double alpha = dt_gps / cfg_.baro_ref_tau_s;
    const double mean_alpha = 1.0 / static_cast<double>(baro_ref_count_);
    if (alpha < mean_alpha) alpha = mean_alpha;
    if (alpha > 1.0) alpha = 1.0;
    baro_ref_ += alpha * ((last_baro_alt_ + pos[2]) - baro_ref_);
  }
  return GpsResult::Accepted;
}

BaroResult Ekf9::update_baro(double baro_alt_m) {
  if (!std::isfinite(baro_alt_m)) return BaroResult::RejectedInvalid;
  if (!initialised_) return BaroResult::NotInitialised;
  last_baro_alt_ = baro_alt_m;
  have_baro_ = true;
  if (!baro_ref_set_) {
    baro_ref_ = baro_alt_m + x_[PD];
    baro_ref_set_ = true;
    baro_ref_count_ = 1;
    return BaroResult::Referenced;
  }
  const double z = baro_ref_ - baro_alt_m;
  const double y = z - x_[PD];
  const double s = P_[PD][PD] + cfg_.r_baro_m2;
  if (y * y > cfg_.baro_gate_sigma * cfg_.baro_gate_sigma * s) {
    ++stats_.baro_rejected;
    return BaroResult::Rejected;
  }
  scalar_update(PD, z, cfg_.r_baro_m2);
  ++stats_.baro_accepted;
  return BaroResult::Accepted;
}

}  // namespace ekf
}  // namespace tfw
