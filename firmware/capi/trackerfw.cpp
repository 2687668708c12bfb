// extern "C" shim over firmware/lib for host tests (see trackerfw.h).
#include "trackerfw.h"

#include <cstdio>
#include <cstring>
#include <memory>
#include <new>

#include "beacon_core.h"
#include "crc16.h"
#include "ekf9.h"
#include "fault_machine.h"
#include "feedback_frame.h"
#include "geodesy.h"
#include "gimbal_command.h"
#include "gimbal_core.h"
#include "notch.h"
#include "slew_limiter.h"
#include "telemetry_frame.h"

using namespace tfw;

namespace {

beacon::NavPvt to_pvt(const tfw_nav_pvt& p) {
  beacon::NavPvt n;
  n.itow_ms = p.itow_ms;
  n.lat_deg7 = p.lat_deg7;
  n.lon_deg7 = p.lon_deg7;
  n.height_hae_mm = p.height_hae_mm;
  n.height_msl_mm = p.height_msl_mm;
  n.vel_n_mms = p.vel_n_mms;
  n.vel_e_mms = p.vel_e_mms;
  n.vel_d_mms = p.vel_d_mms;
  n.h_acc_mm = p.h_acc_mm;
  n.v_acc_mm = p.v_acc_mm;
  n.s_acc_mms = p.s_acc_mms;
  n.fix_type = p.fix_type;
  n.gnss_fix_ok = p.gnss_fix_ok != 0;
  n.num_sv = p.num_sv;
  n.hdop_x100 = p.hdop_x100;
  return n;
}

void to_c(const gimbal::CommandStats& s, tfw_cmd_stats* out) {
  out->lines_ok = s.lines_ok;
  out->rejected_garbage = s.rejected_garbage;
  out->rejected_overlong = s.rejected_overlong;
  out->rejected_number = s.rejected_number;
  out->empty_lines = s.empty_lines;
}

// Bounded transmit buffer standing in for the USB serial port.
class TxBuffer final : public gimbal::ByteSink {
 public:
  static constexpr size_t kCap = 1 << 16;
  void write(const uint8_t* data, size_t len) override {
    for (size_t i = 0; i < len && used_ < kCap; ++i) buf_[used_++] = data[i];
  }
  size_t take(uint8_t* out, size_t cap) {
    const size_t n = used_ < cap ? used_ : cap;
    std::memcpy(out, buf_, n);
    std::memmove(buf_, buf_ + n, used_ - n);
    used_ -= n;
    return n;
  }

 private:
  uint8_t buf_[kCap];
  size_t used_ = 0;
};

// Collects a fault machine's lines ("line\n", or "<prefix>\tline\n").
class LineBuffer final : public gimbal::LineSink {
 public:
  static constexpr size_t kCap = 1 << 20;
  long long prefix = -1;
  void line(const char* text, size_t len) override {
    char num[24];
    int k = 0;
    if (prefix >= 0) k = std::snprintf(num, sizeof num, "%lld\t", prefix);
    if (used_ + static_cast<size_t>(k) + len + 1 > kCap) return;
    std::memcpy(buf_ + used_, num, static_cast<size_t>(k));
    used_ += static_cast<size_t>(k);
    std::memcpy(buf_ + used_, text, len);
    used_ += len;
    buf_[used_++] = '\n';
  }
  size_t take(char* out, size_t cap) {
    if (out == nullptr || cap == 0) return 0;
    const size_t n = used_ < cap - 1 ? used_ : cap - 1;
    std::memcpy(out, buf_, n);
    out[n] = 0;
    used_ = 0;
    return n;
  }

 private:
  char buf_[kCap];
  size_t used_ = 0;
};

struct FaultHandle {
  gimbal::FaultMachine machine;
  LineBuffer lines;
  explicit FaultHandle(gimbal::FaultMode m) : machine(m) {}
};

struct GimbalHandle {
  TxBuffer tx;
  gimbal::GimbalCore core;
  explicit GimbalHandle(const gimbal::GimbalConfig& cfg) : tx(), core(cfg, tx) {}
};

}  // namespace

extern "C" {

const char* tfw_version(void) { return "trackerfw 1.0 (host build)"; }

size_t tfw_struct_size(const char* name) {
  if (name == nullptr) return 0;
  struct Entry {
    const char* n;
    size_t s;
  };
  static const Entry kSizes[] = {
      {"tfw_beacon_v1", sizeof(tfw_beacon_v1)},
      {"tfw_beacon_v2", sizeof(tfw_beacon_v2)},
      {"tfw_nav_pvt", sizeof(tfw_nav_pvt)},
      {"tfw_command", sizeof(tfw_command)},
      {"tfw_cmd_stats", sizeof(tfw_cmd_stats)},
      {"tfw_feedback_v2", sizeof(tfw_feedback_v2)},
      {"tfw_fault_axis", sizeof(tfw_fault_axis)},
      {"tfw_ekf_config", sizeof(tfw_ekf_config)},
      {"tfw_ekf_stats_t", sizeof(tfw_ekf_stats_t)},
      {"tfw_gimbal_tick_out", sizeof(tfw_gimbal_tick_out)},
      {"V1Frame", sizeof(beacon::V1Frame)},
      {"V2Frame", sizeof(beacon::V2Frame)},
      {"FeedbackV1", sizeof(gimbal::FeedbackV1)},
      {"FeedbackV2", sizeof(gimbal::FeedbackV2)},
  };
  for (const Entry& e : kSizes)
    if (std::strcmp(e.n, name) == 0) return e.s;
  return 0;
}

uint16_t tfw_crc16(const uint8_t* data, size_t len) { return crc16_ccitt_false(data, len); }
int tfw_crc16_self_test(void) { return crc16_self_test() ? 1 : 0; }

size_t tfw_beacon_encode_v1(const tfw_beacon_v1* f, uint8_t* out, size_t cap) {
  if (f == nullptr) return 0;
  beacon::V1Body b{};
  b.frame_id = f->frame_id;
  b.timestamp_ms = f->timestamp_ms;
  b.lat_deg7 = f->lat_deg7;
  b.lon_deg7 = f->lon_deg7;
  b.alt_cm = f->alt_cm;
  b.vel_n_cms = f->vel_n_cms;
  b.vel_e_cms = f->vel_e_cms;
  b.vel_d_cms = f->vel_d_cms;
  b.quat_x = f->quat_x;
  b.quat_y = f->quat_y;
  b.quat_z = f->quat_z;
  b.gps_fix = f->gps_fix;
  b.gps_fresh = f->gps_fresh;
  return beacon::encode_v1(b, out, cap);
}

size_t tfw_beacon_encode_v2(const tfw_beacon_v2* f, uint8_t* out, size_t cap) {
  if (f == nullptr) return 0;
  beacon::V2Body b{};
  b.beacon_id = f->beacon_id;
  b.frame_id = f->frame_id;
  b.timestamp_ms = f->timestamp_ms;
  b.itow_ms = f->itow_ms;
  b.lat_deg7 = f->lat_deg7;
  b.lon_deg7 = f->lon_deg7;
  b.height_hae_mm = f->height_hae_mm;
  b.height_msl_mm = f->height_msl_mm;
  b.vel_n_cms = f->vel_n_cms;
  b.vel_e_cms = f->vel_e_cms;
  b.vel_d_cms = f->vel_d_cms;
  b.h_acc_mm = f->h_acc_mm;
  b.v_acc_mm = f->v_acc_mm;
  b.s_acc_mms = f->s_acc_mms;
  b.quat_x = f->quat_x;
  b.quat_y = f->quat_y;
  b.quat_z = f->quat_z;
  b.fix_type = f->fix_type;
  b.flags = f->flags;
  b.hdop_x10 = f->hdop_x10;
  b.num_sv = f->num_sv;
  return beacon::encode_v2(b, out, cap);
}

size_t tfw_beacon_make_frame(int version, uint16_t beacon_id, uint16_t frame_id,
                             uint32_t timestamp_ms, const tfw_nav_pvt* pvt, const float q[4],
                             int gps_fresh, uint8_t* out, size_t cap) {
  if (pvt == nullptr || q == nullptr) return 0;
  const beacon::NavPvt n = to_pvt(*pvt);
  const beacon::Quat qq{q[0], q[1], q[2], q[3]};
  if (version == 1)
    return beacon::encode_v1(beacon::make_v1(frame_id, timestamp_ms, n, qq, gps_fresh != 0), out,
                             cap);
  if (version == 2)
    return beacon::encode_v2(
        beacon::make_v2(beacon_id, frame_id, timestamp_ms, n, qq, gps_fresh != 0), out, cap);
  return 0;
}

int tfw_parse_command_line(const char* line, size_t len, tfw_command* out) {
  gimbal::Command c{gimbal::Axis::Elevation, 0.0};
  const gimbal::LineResult r = gimbal::parse_command_line(line, len, &c);
  if (r == gimbal::LineResult::Ok && out != nullptr) {
    out->axis = static_cast<int32_t>(c.axis);
    out->angle_rad = c.angle_rad;
  }
  return static_cast<int>(r);
}

void* tfw_cmd_parser_new(void) { return new (std::nothrow) gimbal::CommandParser(); }
void tfw_cmd_parser_free(void* p) { delete static_cast<gimbal::CommandParser*>(p); }

size_t tfw_cmd_parser_feed(void* p, const uint8_t* data, size_t len, tfw_command* out,
                           size_t max_out) {
  auto* parser = static_cast<gimbal::CommandParser*>(p);
  size_t n = 0;
  for (size_t i = 0; i < len; ++i) {
    gimbal::Command c{gimbal::Axis::Elevation, 0.0};
    if (parser->feed(data[i], &c) && n < max_out && out != nullptr) {
      out[n].axis = static_cast<int32_t>(c.axis);
      out[n].angle_rad = c.angle_rad;
      ++n;
    }
  }
  return n;
}

void tfw_cmd_parser_stats(const void* p, tfw_cmd_stats* out) {
  to_c(static_cast<const gimbal::CommandParser*>(p)->stats(), out);
}

int tfw_cmd_parser_state(const void* p) {
  return static_cast<int>(static_cast<const gimbal::CommandParser*>(p)->state());
}

size_t tfw_feedback_encode_v1(uint32_t ts, float el, float az, float vqe, float vqa, uint8_t* out,
                              size_t cap) {
  return gimbal::encode_feedback_v1(ts, el, az, vqe, vqa, out, cap);
}

size_t tfw_feedback_encode_v2(const tfw_feedback_v2* f, uint8_t* out, size_t cap) {
  if (f == nullptr) return 0;
  gimbal::FeedbackV2Body b{};
  b.seq = f->seq;
  b.timestamp_us = f->timestamp_us;
  b.el_rad = f->el_rad;
  b.az_rad = f->az_rad;
  b.el_vel_rad_s = f->el_vel_rad_s;
  b.az_vel_rad_s = f->az_vel_rad_s;
  b.vq_el_v = f->vq_el_v;
  b.vq_az_v = f->vq_az_v;
  b.el_target_rad = f->el_target_rad;
  b.az_target_rad = f->az_target_rad;
  b.el_state = f->el_state;
  b.az_state = f->az_state;
  b.el_halt_reason = f->el_halt_reason;
  b.az_halt_reason = f->az_halt_reason;
  b.el_runaways = f->el_runaways;
  b.az_runaways = f->az_runaways;
  b.el_spikes = f->el_spikes;
  b.az_spikes = f->az_spikes;
  b.cmd_ok = f->cmd_ok;
  b.cmd_rejected = f->cmd_rejected;
  b.flags = f->flags;
  return gimbal::encode_feedback_v2(b, out, cap);
}

void* tfw_fault_new(int mode) {
  return new (std::nothrow) FaultHandle(mode == 0 ? gimbal::FaultMode::BoardHalt
                                                  : gimbal::FaultMode::Isolated);
}
void tfw_fault_free(void* h) { delete static_cast<FaultHandle*>(h); }

void tfw_fault_step(void* h, uint32_t t_us, float vel_el, float angle_el, float vq_el,
                    float vel_az, float angle_az, float vq_az, uint8_t* events_out,
                    uint8_t* states_out) {
  auto* f = static_cast<FaultHandle*>(h);
  const float vel[2] = {vel_el, vel_az};
  const float ang[2] = {angle_el, angle_az};
  const float vq[2] = {vq_el, vq_az};
  gimbal::FaultEvent ev[2];
  f->machine.step(t_us, vel, ang, vq, ev, &f->lines);
  for (int a = 0; a < 2; ++a) {
    if (events_out != nullptr) events_out[a] = static_cast<uint8_t>(ev[a]);
    if (states_out != nullptr) states_out[a] = static_cast<uint8_t>(f->machine.axis(a).state());
  }
}

void tfw_fault_axis_status(const void* h, int axis, tfw_fault_axis* out) {
  const auto& a = static_cast<const FaultHandle*>(h)->machine.axis(axis == 0 ? 0 : 1);
  out->state = static_cast<uint8_t>(a.state());
  out->halt_reason = static_cast<uint8_t>(a.halt_reason());
  out->runaways = a.runaways();
  out->watchdog_armed = a.watchdog_armed() ? 1 : 0;
  out->spikes = a.spikes();
  out->since_us = a.since_us();
  out->until_us = a.until_us();
}

size_t tfw_fault_take_lines(void* h, char* out, size_t cap) {
  return static_cast<FaultHandle*>(h)->lines.take(out, cap);
}

size_t tfw_fault_run(int mode, size_t n, const uint32_t* t_us, const float* vel_el,
                     const float* angle_el, const float* vq_el, const float* vel_az,
                     const float* angle_az, const float* vq_az, uint8_t* state_el,
                     uint8_t* state_az, char* lines_out, size_t lines_cap) {
  std::unique_ptr<FaultHandle> h(new (std::nothrow) FaultHandle(
      mode == 0 ? gimbal::FaultMode::BoardHalt : gimbal::FaultMode::Isolated));
  if (!h) return 0;
  FaultHandle& f = *h;
  for (size_t i = 0; i < n; ++i) {
    const float vel[2] = {vel_el[i], vel_az[i]};
    const float ang[2] = {angle_el[i], angle_az[i]};
    const float vq[2] = {vq_el[i], vq_az[i]};
    gimbal::FaultEvent ev[2];
    f.lines.prefix = static_cast<uint32_t>(i);
    f.machine.step(t_us[i], vel, ang, vq, ev, &f.lines);
    if (state_el != nullptr) state_el[i] = static_cast<uint8_t>(f.machine.axis(0).state());
    if (state_az != nullptr) state_az[i] = static_cast<uint8_t>(f.machine.axis(1).state());
  }
  return lines_out != nullptr ? f.lines.take(lines_out, lines_cap) : 0;
}

void tfw_ekf_default_config(tfw_ekf_config* out) {
  const ekf::Config c;
  out->q_accel_m2_s3 = c.q_accel_m2_s3;
  out->q_bias_m2_s5 = c.q_bias_m2_s5;
  out->r_pos_m2 = c.r_pos_m2;
  out->r_vel_m2_s2 = c.r_vel_m2_s2;
  out->r_baro_m2 = c.r_baro_m2;
  out->vertical_factor = c.vertical_factor;
  out->spike_gate_m = c.spike_gate_m;
  out->mahalanobis_gate = c.mahalanobis_gate;
  out->baro_gate_sigma = c.baro_gate_sigma;
  out->init_bias_var_m2_s4 = c.init_bias_var_m2_s4;
  out->gravity_mps2 = c.gravity_mps2;
  out->baro_ref_tau_s = c.baro_ref_tau_s;
  out->max_dt_s = c.max_dt_s;
  out->reinit_after_rejects = c.reinit_after_rejects;
}

void* tfw_ekf_new(const tfw_ekf_config* cfg) {
  ekf::Config c;
  if (cfg != nullptr) {
    c.q_accel_m2_s3 = cfg->q_accel_m2_s3;
    c.q_bias_m2_s5 = cfg->q_bias_m2_s5;
    c.r_pos_m2 = cfg->r_pos_m2;
    c.r_vel_m2_s2 = cfg->r_vel_m2_s2;
    c.r_baro_m2 = cfg->r_baro_m2;
    c.vertical_factor = cfg->vertical_factor;
    c.spike_gate_m = cfg->spike_gate_m;
    c.mahalanobis_gate = cfg->mahalanobis_gate;
    c.baro_gate_sigma = cfg->baro_gate_sigma;
    c.init_bias_var_m2_s4 = cfg->init_bias_var_m2_s4;
    c.gravity_mps2 = cfg->gravity_mps2;
    c.baro_ref_tau_s = cfg->baro_ref_tau_s;
    c.max_dt_s = cfg->max_dt_s;
    c.reinit_after_rejects = static_cast<uint16_t>(cfg->reinit_after_rejects);
  }
  return new (std::nothrow) ekf::Ekf9(c);
}

void tfw_ekf_free(void* h) { delete static_cast<ekf::Ekf9*>(h); }

int tfw_ekf_predict(void* h, const double q[4], const double f[3], double dt) {
  return static_cast<ekf::Ekf9*>(h)->predict(q, f, dt) ? 1 : 0;
}

int tfw_ekf_gps(void* h, const double pos[3], const double vel[3], double h_acc, double s_acc) {
  return static_cast<int>(static_cast<ekf::Ekf9*>(h)->update_gps(pos, vel, h_acc, s_acc));
}

int tfw_ekf_baro(void* h, double alt) {
  return static_cast<int>(static_cast<ekf::Ekf9*>(h)->update_baro(alt));
}

void tfw_ekf_state(const void* h, double x[9], double P[81]) {
  const auto* e = static_cast<const ekf::Ekf9*>(h);
  for (int i = 0; i < 9; ++i) {
    if (x != nullptr) x[i] = e->x()[i];
    if (P != nullptr)
      for (int j = 0; j < 9; ++j) P[i * 9 + j] = e->P(i, j);
  }
}

void tfw_ekf_stats(const void* h, tfw_ekf_stats_t* out) {
  const auto* e = static_cast<const ekf::Ekf9*>(h);
  const ekf::Stats& s = e->stats();
  out->predicts = s.predicts;
  out->predicts_refused = s.predicts_refused;
  out->gps_accepted = s.gps_accepted;
  out->gps_rejected_spike = s.gps_rejected_spike;
  out->gps_rejected_mahalanobis = s.gps_rejected_mahalanobis;
  out->gps_reinit = s.gps_reinit;
  out->baro_accepted = s.baro_accepted;
  out->baro_rejected = s.baro_rejected;
  out->last_mahalanobis2 = e->last_mahalanobis2();
  out->last_innovation_m = e->last_innovation_m();
  out->baro_reference_m = e->baro_reference_m();
}

void tfw_geodetic_to_ecef(double lat, double lon, double h, double out[3]) {
  const geo::Vec3d e = geo::geodetic_to_ecef({lat * geo::kDegToRad, lon * geo::kDegToRad, h});
  out[0] = e.x;
  out[1] = e.y;
  out[2] = e.z;
}

void tfw_ecef_to_geodetic(const double xyz[3], double out[3]) {
  const geo::Geodetic g = geo::ecef_to_geodetic({xyz[0], xyz[1], xyz[2]});
  out[0] = g.lat_rad / geo::kDegToRad;
  out[1] = g.lon_rad / geo::kDegToRad;
  out[2] = g.h_hae_m;
}

void tfw_geodetic_to_ned(double lat0, double lon0, double h0, double lat, double lon, double h,
                         double out[3]) {
  const geo::LocalNed ned({lat0 * geo::kDegToRad, lon0 * geo::kDegToRad, h0});
  const geo::Vec3d v = ned.geodetic_to_ned({lat * geo::kDegToRad, lon * geo::kDegToRad, h});
  out[0] = v.x;
  out[1] = v.y;
  out[2] = v.z;
}

void tfw_ned_to_geodetic(double lat0, double lon0, double h0, const double n[3], double out[3]) {
  const geo::LocalNed ned({lat0 * geo::kDegToRad, lon0 * geo::kDegToRad, h0});
  const geo::Geodetic g = ned.ned_to_geodetic({n[0], n[1], n[2]});
  out[0] = g.lat_rad / geo::kDegToRad;
  out[1] = g.lon_rad / geo::kDegToRad;
  out[2] = g.h_hae_m;
}

void tfw_notch_run(double f0, double bw, double fs, const double* in, double* out, size_t n) {
  BiquadNotch f(f0, bw, fs);
  f.reset(0.0);
  for (size_t i = 0; i < n; ++i) out[i] = f.step(in[i]);
}

double tfw_notch_magnitude(double f0, double bw, double fs, double f_hz) {
  return BiquadNotch(f0, bw, fs).magnitude_at(f_hz);
}

void tfw_slew_run(float rate, float dt, float initial, const float* in, float* out, size_t n) {
  SlewLimiter s(rate);
  s.reset(initial);
  for (size_t i = 0; i < n; ++i) out[i] = s.step(in[i], dt);
}

void* tfw_gimbal_new(int feedback_version, int fault_mode) {
  gimbal::GimbalConfig cfg;
  cfg.feedback_version = static_cast<uint8_t>(feedback_version == 1 ? 1 : 2);
  cfg.fault_mode = fault_mode == 0 ? gimbal::FaultMode::BoardHalt : gimbal::FaultMode::Isolated;
  return new (std::nothrow) GimbalHandle(cfg);
}

void tfw_gimbal_free(void* h) { delete static_cast<GimbalHandle*>(h); }

void tfw_gimbal_rx(void* h, const uint8_t* data, size_t len) {
  static_cast<GimbalHandle*>(h)->core.on_rx(data, len);
}

void tfw_gimbal_tick(void* h, uint32_t now_us, float el_angle, float el_vel, float az_angle,
                     float az_vel, tfw_gimbal_tick_out* out) {
  const gimbal::AxisMeasurement m[2] = {{el_angle, el_vel}, {az_angle, az_vel}};
  const gimbal::TickOutput o = static_cast<GimbalHandle*>(h)->core.tick(now_us, m);
  if (out == nullptr) return;
  for (int a = 0; a < 2; ++a) {
    out->driven[a] = o.driven[a] ? 1 : 0;
    out->events[a] = static_cast<uint8_t>(o.events[a]);
    out->vq_v[a] = o.vq_v[a];
    out->target_rad[a] = o.target_rad[a];
  }
  out->feedback_sent = o.feedback_sent ? 1 : 0;
}

size_t tfw_gimbal_take_tx(void* h, uint8_t* out, size_t cap) {
  return static_cast<GimbalHandle*>(h)->tx.take(out, cap);
}

void tfw_gimbal_cmd_stats(const void* h, tfw_cmd_stats* out) {
  to_c(static_cast<const GimbalHandle*>(h)->core.commands().stats(), out);
}

void* tfw_beacon_new(int frame_version, uint16_t beacon_id, uint16_t frame_interval_ms) {
  beacon::BeaconConfig cfg;
  cfg.frame_version = static_cast<uint8_t>(frame_version == 1 ? 1 : 2);
  cfg.beacon_id = beacon_id;
  cfg.frame_interval_ms = frame_interval_ms;
  return new (std::nothrow) beacon::BeaconCore(cfg);
}

void tfw_beacon_free(void* h) { delete static_cast<beacon::BeaconCore*>(h); }

int tfw_beacon_gps(void* h, const tfw_nav_pvt* pvt) {
  return static_cast<int>(static_cast<beacon::BeaconCore*>(h)->on_gps(to_pvt(*pvt)));
}

int tfw_beacon_baro(void* h, double pa) {
  return static_cast<int>(static_cast<beacon::BeaconCore*>(h)->on_baro(pa));
}

size_t tfw_beacon_imu(void* h, uint32_t now_ms, const float q[4], const float acc[3], float dt,
                      uint8_t* out, size_t cap) {
  return static_cast<beacon::BeaconCore*>(h)->on_imu(now_ms, beacon::Quat{q[0], q[1], q[2], q[3]},
                                                     acc, dt, out, cap);
}

void tfw_beacon_ekf_state(const void* h, double x[9]) {
  const auto& e = static_cast<const beacon::BeaconCore*>(h)->ekf();
  for (int i = 0; i < 9; ++i) x[i] = e.x()[i];
}

}  // extern "C"
