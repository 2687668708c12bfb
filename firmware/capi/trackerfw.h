/* libtrackerfw: a small extern "C" face of firmware/lib for host tests
 * (Python ctypes in tests/test_firmware_host.py). Host-only: the handles
 * below are allocated with new/delete here; firmware/lib itself allocates
 * nothing.
 *
 * Structs use natural alignment and fixed-width types; tfw_struct_size(name)
 * returns sizeof for a name so a binding can check its mirror.
 */
#ifndef TRACKERFW_H
#define TRACKERFW_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

const char* tfw_version(void);
size_t tfw_struct_size(const char* name);

/* CRC-16/CCITT-FALSE */
uint16_t tfw_crc16(const uint8_t* data, size_t len);
int tfw_crc16_self_test(void); /* 1 when "123456789" -> 0x29B1 */

/* Beacon telemetry frames (docs/wire/beacon-frames.md), wire units. */
typedef struct {
  uint16_t frame_id;
  uint32_t timestamp_ms;
  int32_t lat_deg7, lon_deg7;
  int16_t alt_cm, vel_n_cms, vel_e_cms, vel_d_cms;
  int16_t quat_x, quat_y, quat_z;
  uint8_t gps_fix, gps_fresh;
} tfw_beacon_v1;

typedef struct {
  uint16_t beacon_id, frame_id;
  uint32_t timestamp_ms, itow_ms;
  int32_t lat_deg7, lon_deg7, height_hae_mm, height_msl_mm;
  int16_t vel_n_cms, vel_e_cms, vel_d_cms;
  uint16_t h_acc_mm, v_acc_mm, s_acc_mms;
  int16_t quat_x, quat_y, quat_z;
  uint8_t fix_type, flags, hdop_x10, num_sv;
} tfw_beacon_v2;

typedef struct {
  uint32_t itow_ms;
  int32_t lat_deg7, lon_deg7, height_hae_mm, height_msl_mm;
  int32_t vel_n_mms, vel_e_mms, vel_d_mms;
  uint32_t h_acc_mm, v_acc_mm, s_acc_mms;
  uint8_t fix_type, gnss_fix_ok, num_sv;
  uint16_t hdop_x100; /* 0: approximate as hAcc / 3 m */
} tfw_nav_pvt;

size_t tfw_beacon_encode_v1(const tfw_beacon_v1* f, uint8_t* out, size_t cap);
size_t tfw_beacon_encode_v2(const tfw_beacon_v2* f, uint8_t* out, size_t cap);
/* Quantise a NAV-PVT + quaternion (w,x,y,z) into a frame of `version` 1|2. */
size_t tfw_beacon_make_frame(int version, uint16_t beacon_id, uint16_t frame_id,
                             uint32_t timestamp_ms, const tfw_nav_pvt* pvt, const float q_wxyz[4],
                             int gps_fresh, uint8_t* out, size_t cap);

/* Gimbal command lines */
typedef struct {
  int32_t axis; /* 0 elevation 'E', 1 azimuth 'A' */
  double angle_rad;
} tfw_command;

typedef struct {
  uint32_t lines_ok, rejected_garbage, rejected_overlong, rejected_number, empty_lines;
} tfw_cmd_stats;

/* Returns the LineResult code: 0 ok, 1 empty, 2 unknown command, 3 overlong,
 * 4 bad number, 5 out of range. `line` excludes the '\n'. */
int tfw_parse_command_line(const char* line, size_t len, tfw_command* out);
void* tfw_cmd_parser_new(void);
void tfw_cmd_parser_free(void* p);
size_t tfw_cmd_parser_feed(void* p, const uint8_t* data, size_t len, tfw_command* out,
                           size_t max_out);
void tfw_cmd_parser_stats(const void* p, tfw_cmd_stats* out);
int tfw_cmd_parser_state(const void* p); /* CommandParser::State */

/* Gimbal feedback frames (docs/wire/gimbal-link.md) */
typedef struct {
  uint16_t seq;
  uint32_t timestamp_us;
  float el_rad, az_rad, el_vel_rad_s, az_vel_rad_s, vq_el_v, vq_az_v, el_target_rad,
      az_target_rad;
  uint8_t el_state, az_state, el_halt_reason, az_halt_reason, el_runaways, az_runaways;
  uint16_t el_spikes, az_spikes, cmd_ok, cmd_rejected;
  uint8_t flags;
} tfw_feedback_v2;

size_t tfw_feedback_encode_v1(uint32_t timestamp_us, float el_rad, float az_rad, float vq_el_v,
                              float vq_az_v, uint8_t* out, size_t cap);
size_t tfw_feedback_encode_v2(const tfw_feedback_v2* f, uint8_t* out, size_t cap);

/* Fault state machine (mode 0 board_halt (our whole-board build), 1 isolated); semantics: the SPEC in
 * common/models/fault_machine.py. Times are absolute tick times in us. */
typedef struct {
  uint8_t state, halt_reason, runaways, watchdog_armed;
  uint16_t spikes;
  uint32_t since_us, until_us;
} tfw_fault_axis;

void* tfw_fault_new(int mode);
void tfw_fault_free(void* h);
/* One tick; events_out[2] and states_out[2] (el, az) may be NULL. Printed
 * lines accumulate in the handle (tfw_fault_take_lines). */
void tfw_fault_step(void* h, uint32_t t_us, float vel_el, float angle_el, float vq_el,
                    float vel_az, float angle_az, float vq_az, uint8_t* events_out,
                    uint8_t* states_out);
void tfw_fault_axis_status(const void* h, int axis, tfw_fault_axis* out);
/* Moves the accumulated lines, each ended by '\n', NUL-terminated, to out;
 * returns their length (truncated to cap - 1). */
size_t tfw_fault_take_lines(void* h, char* out, size_t cap);
/* A whole trace: arrays of n; states out n each (may be NULL); lines as
 * "<tick index>\t<line>\n" into lines_out (may be NULL), returns its length. */
size_t tfw_fault_run(int mode, size_t n, const uint32_t* t_us, const float* vel_el,
                     const float* angle_el, const float* vq_el, const float* vel_az,
                     const float* angle_az, const float* vq_az, uint8_t* state_el,
                     uint8_t* state_az, char* lines_out, size_t lines_cap);

/* Airborne EKF */
typedef struct {
  double q_accel_m2_s3, q_bias_m2_s5, r_pos_m2, r_vel_m2_s2, r_baro_m2, vertical_factor,
      spike_gate_m, mahalanobis_gate, baro_gate_sigma, init_bias_var_m2_s4, gravity_mps2,
      baro_ref_tau_s, max_dt_s;
  uint32_t reinit_after_rejects;
} tfw_ekf_config;

typedef struct {
  uint32_t predicts, predicts_refused, gps_accepted, gps_rejected_spike, gps_rejected_mahalanobis,
      gps_reinit, baro_accepted, baro_rejected;
  double last_mahalanobis2, last_innovation_m, baro_reference_m;
} tfw_ekf_stats_t;

void tfw_ekf_default_config(tfw_ekf_config* out);
void* tfw_ekf_new(const tfw_ekf_config* cfg); /* NULL: defaults */
void tfw_ekf_free(void* h);
int tfw_ekf_predict(void* h, const double q_wxyz[4], const double f_body[3], double dt_s);
int tfw_ekf_gps(void* h, const double pos_ned[3], const double vel_ned[3], double h_acc_m,
                double s_acc_mps); /* GpsResult */
int tfw_ekf_baro(void* h, double baro_alt_m); /* BaroResult */
void tfw_ekf_state(const void* h, double x[9], double P[81]); /* P may be NULL */
void tfw_ekf_stats(const void* h, tfw_ekf_stats_t* out);

/* WGS-84 (degrees, metres above the ellipsoid) */
void tfw_geodetic_to_ecef(double lat_deg, double lon_deg, double h_hae_m, double out_xyz[3]);
void tfw_ecef_to_geodetic(const double xyz[3], double out_lat_lon_h[3]);
void tfw_geodetic_to_ned(double lat0_deg, double lon0_deg, double h0_m, double lat_deg,
                         double lon_deg, double h_m, double out_ned[3]);
void tfw_ned_to_geodetic(double lat0_deg, double lon0_deg, double h0_m, const double ned[3],
                         double out_lat_lon_h[3]);

/* Notch and slew limiter over arrays */
void tfw_notch_run(double f0_hz, double bw_hz, double fs_hz, const double* in, double* out,
                   size_t n);
double tfw_notch_magnitude(double f0_hz, double bw_hz, double fs_hz, double f_hz);
void tfw_slew_run(float max_rate, float dt_s, float initial, const float* in, float* out,
                  size_t n);

/* Gimbal controller core with an internal transmit buffer */
typedef struct {
  uint8_t driven[2];
  uint8_t events[2];
  float vq_v[2];
  float target_rad[2];
  uint8_t feedback_sent;
} tfw_gimbal_tick_out;

void* tfw_gimbal_new(int feedback_version, int fault_mode);
void tfw_gimbal_free(void* h);
void tfw_gimbal_rx(void* h, const uint8_t* data, size_t len);
void tfw_gimbal_tick(void* h, uint32_t now_us, float el_angle, float el_vel, float az_angle,
                     float az_vel, tfw_gimbal_tick_out* out);
/* Moves up to cap bytes of pending output (frames + text) to out. */
size_t tfw_gimbal_take_tx(void* h, uint8_t* out, size_t cap);
void tfw_gimbal_cmd_stats(const void* h, tfw_cmd_stats* out);

/* Airborne beacon core */
void* tfw_beacon_new(int frame_version, uint16_t beacon_id, uint16_t frame_interval_ms);
void tfw_beacon_free(void* h);
int tfw_beacon_gps(void* h, const tfw_nav_pvt* pvt);
int tfw_beacon_baro(void* h, double pressure_pa);
size_t tfw_beacon_imu(void* h, uint32_t now_ms, const float q_wxyz[4], const float accel_body[3],
                      float dt_s, uint8_t* out, size_t cap);
void tfw_beacon_ekf_state(const void* h, double x[9]);

#ifdef __cplusplus
}
#endif

#endif /* TRACKERFW_H */
