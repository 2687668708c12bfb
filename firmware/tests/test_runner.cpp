// Host unit tests of firmware/lib: plain checks, no framework.
// Prints one line per failed check and, last, "N passed, N failed".
#include <cmath>
#include <cstdio>
#include <cstring>

#include "beacon_core.h"
#include "crc16.h"
#include "ekf9.h"
#include "fault_machine.h"
#include "feedback_frame.h"
#include "geodesy.h"
#include "gimbal_command.h"
#include "gimbal_core.h"
#include "notch.h"
#include "pid.h"
#include "slew_limiter.h"
#include "telemetry_frame.h"
#include "text_out.h"

using namespace tfw;

namespace {

// M_PI is POSIX, not C++17: newlib does not declare it under -std=c++17.
constexpr double kPi = 3.14159265358979323846;

int g_passed = 0, g_failed = 0;
const char* g_test = "";

void check(bool ok, const char* what, int line) {
  if (ok) {
    ++g_passed;
  } else {
    ++g_failed;
    std::printf("FAIL %s:%d: %s\n", g_test, line, what);
  }
}

#define CHECK(c) check((c), #c, __LINE__)
#define CHECK_NEAR(a, b, tol) check(std::fabs((a) - (b)) <= (tol), #a " ~ " #b, __LINE__)
#define TEST(name) static void name()
#define RUN(name)   \
  do {              \
    g_test = #name; \
    name();         \
  } while (0)

uint16_t le16(const uint8_t* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }

// Deterministic pseudo-random numbers (no <random> state differences across libcs).
struct Lcg {
  uint64_t s;
  explicit Lcg(uint64_t seed) : s(seed) {}
  uint32_t next() {
    s = s * 6364136223846793005ull + 1442695040888963407ull;
    return static_cast<uint32_t>(s >> 33);
  }
  double uniform() { return next() / 2147483648.0; }  // [0, 1)
  double gauss() {
    double u1 = uniform(), u2 = uniform();
    if (u1 < 1e-12) u1 = 1e-12;
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }
};

// ---------------------------------------------------------------- CRC, frames

TEST(crc_check_value) {
  CHECK(crc16_self_test());
  const uint8_t s[] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  CHECK(crc16_ccitt_false(s, 9) == 0x29B1);
  // In pieces equals in one go.
  CHECK(crc16_ccitt_false(s + 4, 5, crc16_ccitt_false(s, 4)) == 0x29B1);
  CHECK(crc16_ccitt_false(nullptr, 0) == 0xFFFF);
}

TEST(beacon_v1_layout) {
  beacon::V1Body b{};
  b.frame_id = 0x1234;
  b.timestamp_ms = 0xA1B2C3D4u;
  b.lat_deg7 = -123456789;
  b.lon_deg7 = 987654321;
  b.alt_cm = -200;
  b.vel_n_cms = 1;
  b.vel_e_cms = -2;
  b.vel_d_cms = 3;
  b.quat_x = 100;
  b.quat_y = -100;
  b.quat_z = 32767;
  b.gps_fix = 0x34;
  b.gps_fresh = 1;
  uint8_t out[40];
  CHECK(beacon::encode_v1(b, out, 33) == 0);
  CHECK(beacon::encode_v1(b, out, sizeof out) == 34);
  CHECK(out[0] == 0xAA && out[1] == 0x55);
  CHECK(le16(out + 2) == 0x1234);
  CHECK(out[4] == 0xD4 && out[7] == 0xA1);
  CHECK(out[30] == 0x34 && out[31] == 1);
  CHECK(le16(out + 32) == crc16_ccitt_false(out + 2, 30));
}

TEST(beacon_v2_layout) {
  beacon::V2Body b{};
  b.beacon_id = 7;
  b.frame_id = 65535;
  b.itow_ms = 604799999u;
  b.height_hae_mm = 1500123;
  b.fix_type = 3;
  b.flags = beacon::kV2FlagGnssFixOk | beacon::kV2FlagGpsFresh;
  b.num_sv = 17;
  uint8_t out[56];
  CHECK(beacon::encode_v2(b, out, sizeof out) == 56);
  CHECK(out[0] == 0xAA && out[1] == 0x56 && out[2] == 51 && out[3] == 2);
  CHECK(le16(out + 4) == 7 && le16(out + 6) == 65535);
  uint32_t itow;
  std::memcpy(&itow, out + 12, 4);
  CHECK(itow == 604799999u);
  CHECK(out[50] == 3 && out[51] == 3 && out[53] == 17);
  CHECK(le16(out + 54) == crc16_ccitt_false(out + 2, 52));
}

TEST(beacon_quantisation) {
  beacon::NavPvt p;
  p.lat_deg7 = 473977420;
  p.lon_deg7 = 85455940;
  p.height_msl_mm = 400000;  // 400 m: saturates v1's int16 cm
  p.height_hae_mm = 447000;
  p.vel_n_mms = 1234;   // -> 123 cm/s
  p.vel_e_mms = -1235;  // -> -124 (half away from zero)
  p.vel_d_mms = 400000; // clamps to 32767
  p.h_acc_mm = 2500;    // HDOP ~ 0.833 -> x2 = 1.67 -> 2 ; x10 = 8
  p.fix_type = 3;
  p.gnss_fix_ok = true;
  beacon::Quat q{-0.7071068f, 0.0f, 0.0f, -0.7071068f};  // w < 0: flipped
  const beacon::V1Body b = beacon::make_v1(1, 2, p, q, true);
  CHECK(b.alt_cm == 32767);
  CHECK(b.vel_n_cms == 123 && b.vel_e_cms == -124 && b.vel_d_cms == 32767);
  CHECK(b.quat_z == 23170);  // +0.7071 * 32767
  CHECK(b.gps_fix == 0x32);
  p.height_msl_mm = -400000;
  CHECK(beacon::make_v1(1, 2, p, q, true).alt_cm == -32768);  // the int16 extreme: "clamped"
  p.height_msl_mm = -327670;
  CHECK(beacon::make_v1(1, 2, p, q, true).alt_cm == -32767);  // a real -327.67 m
  const beacon::V2Body c = beacon::make_v2(9, 1, 2, p, q, false);
  CHECK(c.hdop_x10 == 8 && c.flags == beacon::kV2FlagGnssFixOk);
  CHECK(c.h_acc_mm == 2500 && c.height_hae_mm == 447000);
  p.h_acc_mm = 1000000;  // clamps to 65535 mm, HDOP nibble 15
  CHECK(beacon::make_v2(9, 1, 2, p, q, true).h_acc_mm == 65535);
  CHECK((beacon::make_v1(1, 2, p, q, true).gps_fix & 0x0F) == 15);
  int16_t xyz[3];
  beacon::quantize_quat(beacon::Quat{0.0f, 0.0f, 0.0f, 0.0f}, xyz);
  CHECK(xyz[0] == 0 && xyz[1] == 0 && xyz[2] == 0);
}

// ---------------------------------------------------------------- geodesy

TEST(geodesy_known_values) {
  const geo::Vec3d e = geo::geodetic_to_ecef({0.0, 0.0, 0.0});
  CHECK_NEAR(e.x, geo::kWgs84A, 1e-6);
  CHECK_NEAR(e.y, 0.0, 1e-6);
  const geo::Vec3d pole = geo::geodetic_to_ecef({kPi / 2, 0.0, 100.0});
  CHECK_NEAR(pole.z, geo::kWgs84A * (1 - geo::kWgs84F) + 100.0, 1e-6);
  const geo::Geodetic gp = geo::ecef_to_geodetic(pole);
  CHECK_NEAR(gp.lat_rad, kPi / 2, 1e-12);
  CHECK_NEAR(gp.h_hae_m, 100.0, 1e-6);
  Lcg r(1);
  double worst_h = 0.0, worst_lat = 0.0;
  for (int i = 0; i < 2000; ++i) {
    const geo::Geodetic g{(r.uniform() - 0.5) * kPi * 0.999, (r.uniform() - 0.5) * 2 * kPi,
                          -1000.0 + r.uniform() * 50000.0};
    const geo::Geodetic b = geo::ecef_to_geodetic(geo::geodetic_to_ecef(g));
    worst_h = std::fmax(worst_h, std::fabs(b.h_hae_m - g.h_hae_m));
    worst_lat = std::fmax(worst_lat, std::fabs(b.lat_rad - g.lat_rad));
  }
  CHECK(worst_h < 1e-6);
  CHECK(worst_lat < 1e-12);
}

TEST(geodesy_ned) {
  const geo::Geodetic o{47.0 * geo::kDegToRad, 8.0 * geo::kDegToRad, 500.0};
  const geo::LocalNed ned(o);
  const geo::Vec3d z = ned.geodetic_to_ned(o);
  CHECK_NEAR(z.x, 0.0, 1e-6);
  CHECK_NEAR(z.z, 0.0, 1e-6);
  // 100 m straight up is -100 m down.
  const geo::Vec3d up = ned.geodetic_to_ned({o.lat_rad, o.lon_rad, 600.0});
  CHECK_NEAR(up.z, -100.0, 1e-6);
  // 0.001 deg north: ~111 m north (meridian radius at 47 deg), down > 0 (curvature).
  const geo::Vec3d n = ned.geodetic_to_ned({o.lat_rad + 0.001 * geo::kDegToRad, o.lon_rad, 500.0});
  CHECK(n.x > 110.0 && n.x < 112.0 && std::fabs(n.y) < 1e-6 && n.z > 0.0);
  // 10 km east: earth curvature drops the point ~7.8 m below the tangent plane.
  const geo::Vec3d far = ned.ecef_to_ned(ned.ned_to_ecef({0.0, 10000.0, 0.0}));
  CHECK_NEAR(far.y, 10000.0, 1e-6);
  const geo::Geodetic g = ned.ned_to_geodetic({0.0, 10000.0, 0.0});
  CHECK(g.h_hae_m > 507.0 && g.h_hae_m < 509.0);
}

// ---------------------------------------------------------------- commands

TEST(command_lines) {
  gimbal::Command c{gimbal::Axis::Elevation, 0.0};
  using LR = gimbal::LineResult;
  CHECK(gimbal::parse_command_line("E1.570796", 9, &c) == LR::Ok);
  CHECK(c.axis == gimbal::Axis::Elevation && c.angle_rad == 1.570796);
  CHECK(gimbal::parse_command_line("A-0.3490\r", 9, &c) == LR::Ok);
  CHECK(c.axis == gimbal::Axis::Azimuth && c.angle_rad == -0.349);
  CHECK(gimbal::parse_command_line("A+.5", 4, &c) == LR::Ok && c.angle_rad == 0.5);
  CHECK(gimbal::parse_command_line("E7.", 3, &c) == LR::Ok && c.angle_rad == 7.0);
  CHECK(gimbal::parse_command_line("", 0, &c) == LR::Empty);
  CHECK(gimbal::parse_command_line("\r", 1, &c) == LR::Empty);
  CHECK(gimbal::parse_command_line("X1.0", 4, &c) == LR::UnknownCommand);
  CHECK(gimbal::parse_command_line("e1.0", 4, &c) == LR::UnknownCommand);
  CHECK(gimbal::parse_command_line("E", 1, &c) == LR::BadNumber);
  CHECK(gimbal::parse_command_line("E.", 2, &c) == LR::BadNumber);
  CHECK(gimbal::parse_command_line("Enan", 4, &c) == LR::BadNumber);
  CHECK(gimbal::parse_command_line("Einf", 4, &c) == LR::BadNumber);
  CHECK(gimbal::parse_command_line("E1e3", 4, &c) == LR::BadNumber);
  CHECK(gimbal::parse_command_line("E1.0 ", 5, &c) == LR::BadNumber);
  CHECK(gimbal::parse_command_line("E--1", 4, &c) == LR::BadNumber);
  CHECK(gimbal::parse_command_line("E100.000001", 11, &c) == LR::OutOfRange);
  CHECK(gimbal::parse_command_line("E-100", 5, &c) == LR::Ok);
  const char* l32 = "E0.000000000000000000000000000001";  // 33 bytes
  CHECK(gimbal::parse_command_line(l32, 33, &c) == LR::Overlong);
  CHECK(gimbal::parse_command_line(l32, 32, &c) == LR::BadNumber);  // 31 digits > 15
  CHECK(gimbal::parse_command_line("E-1.23456789012345", 18, &c) == LR::Ok);  // 15 digits
  CHECK(c.angle_rad == -1.23456789012345);
  CHECK(gimbal::parse_command_line("E-1.234567890123456", 19, &c) == LR::BadNumber);  // 16
}

TEST(command_parser_stream) {
  gimbal::CommandParser p;
  const char* s =
      "E1.5\nA-2.25\r\n\nXYZ\nEnan\nE123456789012345678901234567890123456789\nA0.125\n";
  gimbal::Command out[8];
  const size_t n = p.feed(reinterpret_cast<const uint8_t*>(s), std::strlen(s), out, 8);
  CHECK(n == 3);
  CHECK(out[0].angle_rad == 1.5 && out[1].angle_rad == -2.25 && out[2].angle_rad == 0.125);
  CHECK(p.stats().lines_ok == 3);
  CHECK(p.stats().empty_lines == 1);
  CHECK(p.stats().rejected_garbage == 1);
  CHECK(p.stats().rejected_number == 1);
  CHECK(p.stats().rejected_overlong == 1);
  CHECK(p.state() == gimbal::CommandParser::State::InLine);
  // Garbage never crashes and never yields a command outside the limits.
  Lcg r(7);
  bool bounded = true;
  for (int i = 0; i < 200000; ++i) {
    uint8_t b = static_cast<uint8_t>(r.next());
    if ((r.next() & 7) == 0) b = '\n';
    if ((r.next() & 7) == 1) b = static_cast<uint8_t>("EA0123456789.-+"[r.next() % 15]);
    gimbal::Command c{gimbal::Axis::Elevation, 0.0};
    if (p.feed(b, &c)) bounded = bounded && std::isfinite(c.angle_rad) && std::fabs(c.angle_rad) <= 100.0;
  }
  CHECK(bounded);
  // It resynchronises on the next newline.
  const char* t = "\nE0.25\n";
  CHECK(p.feed(reinterpret_cast<const uint8_t*>(t), 7, out, 8) == 1 && out[0].angle_rad == 0.25);
}

TEST(fixed_decimal_exact) {
  double v = 0;
  CHECK(gimbal::parse_fixed_decimal("0.1", 3, &v) && v == 0.1);
  CHECK(gimbal::parse_fixed_decimal("-3.141593", 9, &v) && v == -3.141593);
  CHECK(gimbal::parse_fixed_decimal("000012.500000", 13, &v) && v == 12.5);
  CHECK(gimbal::parse_fixed_decimal("0.12345678901234", 16, &v) && v == 0.12345678901234);
  CHECK(gimbal::parse_fixed_decimal("0.000001", 8, &v) && v == 0.000001);
  CHECK(gimbal::parse_fixed_decimal("99.999999", 9, &v) && v == 99.999999);
  CHECK(!gimbal::parse_fixed_decimal("1.2.3", 5, &v));
  CHECK(!gimbal::parse_fixed_decimal("+", 1, &v));
}

// ---------------------------------------------------------------- feedback

TEST(feedback_frames) {
  uint8_t out[64];
  CHECK(gimbal::encode_feedback_v1(0x01020304u, 1.0f, -2.0f, 0.5f, -0.25f, out, 20) == 0);
  CHECK(gimbal::encode_feedback_v1(0x01020304u, 1.0f, -2.0f, 0.5f, -0.25f, out, 64) == 21);
  CHECK(out[0] == 'F' && out[1] == 0x04 && out[4] == 0x01);
  float f;
  std::memcpy(&f, out + 5, 4);
  CHECK(f == 1.0f);
  std::memcpy(&f, out + 17, 4);
  CHECK(f == -0.25f);
  gimbal::FeedbackV2Body b{};
  b.seq = 5;
  b.el_spikes = 11;
  b.flags = 3;
  CHECK(gimbal::encode_feedback_v2(b, out, sizeof out) == 59);
  CHECK(out[0] == 0xAA && out[1] == 0x47 && out[2] == 54 && out[3] == 2);
  CHECK(le16(out + 48) == 11 && out[56] == 3);
  CHECK(le16(out + 57) == crc16_ccitt_false(out + 2, 55));
}

// ---------------------------------------------------------------- filters

TEST(notch_response) {
  BiquadNotch n;
  CHECK(n.magnitude_at(4.85) < 1e-6);
  CHECK_NEAR(n.magnitude_at(0.0), 1.0, 1e-9);
  CHECK_NEAR(n.magnitude_at(50.0), 1.0, 1e-3);
  CHECK(n.magnitude_at(4.8) < 0.15 && n.magnitude_at(4.9) < 0.15);
  // -3 dB edges about 1 Hz apart.
  CHECK_NEAR(n.magnitude_at(4.85 - 0.5), std::sqrt(0.5), 0.03);
  CHECK_NEAR(n.magnitude_at(4.85 + 0.5), std::sqrt(0.5), 0.03);
  CHECK(n.magnitude_at(1.0) > 0.95 && n.magnitude_at(10.0) > 0.95);
  // A 4.85 Hz sine is removed in steady state; a constant passes with no transient.
  n.reset(0.0);
  double peak = 0.0;
  for (int i = 0; i < 40000; ++i) {
    const double y = n.step(std::sin(2 * kPi * 4.85 * i / 2000.0));
    if (i > 30000) peak = std::fmax(peak, std::fabs(y));
  }
  CHECK(peak < 0.01);
  BiquadNotch c;
  double worst = 0.0;
  for (int i = 0; i < 100; ++i) worst = std::fmax(worst, std::fabs(c.step(1.25) - 1.25));
  CHECK(worst < 1e-12);
  // A NaN reading passes through and does not stay in the state.
  BiquadNotch r;
  for (int i = 0; i < 100; ++i) r.step(0.5);
  CHECK(std::isnan(r.step(NAN)) && !r.primed());
  CHECK(std::isinf(r.step(INFINITY)));
  CHECK(r.step(0.75) == 0.75);
  double after = 0.0;
  for (int i = 0; i < 100; ++i) after = r.step(0.75);
  CHECK(std::fabs(after - 0.75) < 1e-12);
  BiquadNotch bad;
  CHECK(!bad.configure(1500.0, 1.0, 2000.0));
  CHECK(bad.step(3.0) == 3.0);
}

TEST(slew_limiter) {
  SlewLimiter s(2.0f);
  CHECK(s.step(5.0f, 0.01f) == 5.0f);  // first input primes
  s.reset(0.0f);
  CHECK_NEAR(s.step(1.0f, 0.1f), 0.2f, 1e-6);
  CHECK(s.limited());
  for (int i = 0; i < 10; ++i) s.step(1.0f, 0.1f);
  CHECK(s.value() == 1.0f && !s.limited());
  CHECK(s.step(NAN, 0.1f) == 1.0f);
  CHECK_NEAR(s.step(-5.0f, 0.5f), 0.0f, 1e-6);
}

TEST(pid_antiwindup) {
  Pid p(PidGains{1.0f, 10.0f, 0.0f, 2.0f});
  for (int i = 0; i < 1000; ++i) p.step(5.0f, 0.0f, 0.001f);  // saturated throughout
  CHECK(p.integral() <= 2.0f);
  CHECK(p.step(5.0f, 0.0f, 0.001f) == 2.0f);
  // Reversal: output leaves saturation at once (no wound-up integral).
  CHECK(p.step(-1.0f, 0.0f, 0.001f) < 2.0f);
}

TEST(text_line) {
  TextLine t;
  t.str("GLITCH [E]: recovered after ").u32(2000).str("ms").endl();
  CHECK(std::strcmp(t.data(), "GLITCH [E]: recovered after 2000ms\r\n") == 0);
  t.clear();
  t.fixed(-1.23456, 3).ch(' ').fixed(0.0625, 3).ch(' ').fixed(-0.0001, 2).ch(' ').i32(-42);
  CHECK(std::strcmp(t.data(), "-1.235 0.062 -0.00 -42") == 0);  // as printf("%.3f")
  t.clear();
  t.fixed(0.1875, 3).ch(' ').fixed(2.5, 0).ch(' ').fixed(NAN, 3).ch(' ').fixed(-INFINITY, 1);
  CHECK(std::strcmp(t.data(), "0.188 2 nan -inf") == 0);
}

// ---------------------------------------------------------------- faults

constexpr uint32_t kTick = 500;  // 2 kHz

int ticks(double s) { return static_cast<int>(s * 1e6 / kTick + 0.5); }

// Drives one axis (elevation) of a FaultMachine with a clock; azimuth calm.
struct OneAxis : gimbal::LineSink {
  gimbal::FaultMachine m;
  uint32_t t = 1000000;
  char last[128] = {};
  int nlines = 0;
  explicit OneAxis(gimbal::FaultMode mode = gimbal::FaultMode::Isolated) : m(mode) {}
  void line(const char* text, size_t len) override {
    const size_t n = len < sizeof last - 1 ? len : sizeof last - 1;
    std::memcpy(last, text, n);
    last[n] = 0;
    ++nlines;
  }
  gimbal::FaultEvent step(float vel, float angle) {
    const float v[2] = {vel, 0.0f}, a[2] = {angle, 0.0f}, q[2] = {0.0f, 0.0f};
    gimbal::FaultEvent ev[2];
    t += kTick;
    m.step(t, v, a, q, ev, this);
    return ev[0];
  }
  const gimbal::AxisFaultMachine& ax() const { return m.axis(0); }
};

TEST(fault_spike_hold_recover) {
  OneAxis o;
  CHECK(o.step(41.0f, 0.0f) == gimbal::FaultEvent::Spike);
  CHECK(o.ax().state() == gimbal::FaultState::GlitchHold && o.ax().spikes() == 1);
  CHECK(o.nlines == 1 + 1 + 1);  // SPIKE, dump header, one ring sample
  int recovered_at = -1;
  for (int i = 1; i <= ticks(2.0); ++i) {
    if (o.step(0.5f, 0.0f) == gimbal::FaultEvent::GlitchRecovered) recovered_at = i;
  }
  CHECK(recovered_at == ticks(2.0));  // exactly 2 s after the spike
  CHECK(std::strcmp(o.last, "GLITCH [E]: recovered after 2000ms") == 0);
  CHECK(o.ax().driven());
  // Still moving at the checkpoint: extended by 2 s.
  CHECK(o.step(-45.0f, 0.0f) == gimbal::FaultEvent::Spike);
  int extended = 0, rec = -1;
  for (int i = 1; i <= ticks(5.0); ++i) {
    const float w = i <= ticks(2.5) ? 5.0f : 0.0f;
    const gimbal::FaultEvent e = o.step(w, 0.0f);
    if (e == gimbal::FaultEvent::GlitchExtended) {
      ++extended;
      CHECK(std::strcmp(o.last, "GLITCH [E]: hold extended, vel 5.000") == 0);
    }
    if (e == gimbal::FaultEvent::GlitchRecovered) rec = i;
  }
  CHECK(extended == 1 && rec == ticks(4.0));
  // NaN velocity compares false (as in the Python model): no spike.
  CHECK(o.step(NAN, 0.0f) == gimbal::FaultEvent::None);
}

TEST(fault_runaway_vs_glitch) {
  OneAxis o;
  // 20 rad/s but the angle barely moves (sensor glitch): no runaway.
  for (int i = 0; i < ticks(1.0); ++i) CHECK(o.step(20.0f, 0.3f) == gimbal::FaultEvent::None);
  CHECK(o.ax().watchdog_armed());
  o.step(0.0f, 0.3f);
  CHECK(!o.ax().watchdog_armed());
  int fired = -1;
  float angle = 0.0f;
  for (int i = 0; i < ticks(1.0) && fired < 0; ++i) {
    angle += 20.0f * kTick * 1e-6f;
    if (o.step(20.0f, angle) == gimbal::FaultEvent::Runaway) fired = i;
  }
  CHECK(fired == ticks(0.5));  // armed on tick 0, 500 ms later
  CHECK(o.ax().state() == gimbal::FaultState::RunawayPause && o.ax().runaways() == 1);
  int resumed = -1;
  for (int i = 1; i <= ticks(2.0); ++i)
    if (o.step(30.0f, angle) == gimbal::FaultEvent::RunawayResumed) resumed = i;
  CHECK(resumed == ticks(2.0));
  CHECK(std::strcmp(o.last, "RUNAWAY [E]: resumed after 2000ms") == 0);
  CHECK(o.ax().driven());
}

TEST(fault_tier3) {
  OneAxis o;
  for (int k = 1; k <= 4; ++k) {
    float angle = 0.0f;
    gimbal::FaultEvent last = gimbal::FaultEvent::None;
    for (int i = 0; i <= ticks(0.5); ++i) {
      angle += 0.02f;
      last = o.step(20.0f, angle);
    }
    if (k <= 3) {
      CHECK(last == gimbal::FaultEvent::Runaway);
      for (int i = 0; i < ticks(2.0); ++i) o.step(0.0f, angle);
      CHECK(o.ax().driven());
    } else {
      CHECK(last == gimbal::FaultEvent::Halted);
      CHECK(o.ax().halt_reason() == gimbal::HaltReason::Runaways);
      CHECK(std::strcmp(o.last, "HALT [E]: runaways > 3") == 0);
    }
  }
  for (int i = 0; i < 1000; ++i) CHECK(o.step(0.0f, 0.0f) == gimbal::FaultEvent::None);
  CHECK(o.ax().state() == gimbal::FaultState::Halted);

  OneAxis s;
  for (int k = 1; k <= 11; ++k) {
    const gimbal::FaultEvent e = s.step(50.0f, 0.0f);
    CHECK(e == (k <= 10 ? gimbal::FaultEvent::Spike : gimbal::FaultEvent::Halted));
    for (int i = 0; i < ticks(2.0) && k <= 10; ++i) s.step(0.0f, 0.0f);
  }
  CHECK(s.ax().halt_reason() == gimbal::HaltReason::Spikes);
  CHECK(std::strcmp(s.last, "HALT [E]: spikes > 10") == 0);

  OneAxis g;
  g.step(50.0f, 0.0f);
  int halted = -1;
  for (int i = 1; i <= ticks(31.0) && halted < 0; ++i)
    if (g.step(10.0f, 0.0f) == gimbal::FaultEvent::Halted) halted = i;
  CHECK(halted == ticks(30.0));  // at the 30 s checkpoint
  CHECK(g.ax().halt_reason() == gimbal::HaltReason::GlitchHold);
  CHECK(std::strcmp(g.last, "HALT [E]: glitch hold > 30s") == 0);
}

TEST(fault_isolation) {
  for (int mode = 0; mode < 2; ++mode) {
    OneAxis o(mode == 0 ? gimbal::FaultMode::BoardHalt : gimbal::FaultMode::Isolated);
    for (int k = 0; k < 11; ++k) {
      o.step(50.0f, 0.0f);
      for (int i = 0; i < ticks(2.0) && k < 10; ++i) o.step(0.0f, 0.0f);
    }
    CHECK(o.m.axis(0).state() == gimbal::FaultState::Halted);
    if (mode == 0) {
      CHECK(o.m.axis(1).state() == gimbal::FaultState::Halted);
      CHECK(o.m.axis(1).halt_reason() == gimbal::HaltReason::OtherAxis);
      CHECK(std::strcmp(o.last, "HALT [A]: board halted by [E]") == 0);
    } else {
      CHECK(o.m.axis(1).driven());
    }
  }
}

TEST(fault_time_wrap) {
  // micros() wraps every 71.6 minutes: a hold that straddles the wrap still lasts 2 s.
  gimbal::FaultMachine m;
  uint32_t t = 0xFFFFFFFFu - 1000000u;
  const float spike[2] = {50.0f, 0.0f}, calm[2] = {0.0f, 0.0f}, z[2] = {0.0f, 0.0f};
  gimbal::FaultEvent ev[2];
  m.step(t, spike, z, z, ev, nullptr);
  int rec = -1;
  for (int i = 1; i <= ticks(3.0) && rec < 0; ++i) {
    t += kTick;
    m.step(t, calm, z, z, ev, nullptr);
    if (ev[0] == gimbal::FaultEvent::GlitchRecovered) rec = i;
  }
  CHECK(rec == ticks(2.0));
}

// ---------------------------------------------------------------- EKF

struct Flight {
  // Truth: a horizontal circle (radius r, speed v) at constant height plus a
  // slow climb; body axes aligned with the velocity (yaw = heading).
  double r = 150.0, v = 20.0, climb = 1.0;
  void at(double t, double p[3], double vel[3], double a[3], double q[4]) const {
    const double w = v / r, th = w * t;
    p[0] = r * std::sin(th);
    p[1] = r * (1 - std::cos(th));
    p[2] = -50.0 - climb * t;
    vel[0] = v * std::cos(th);
    vel[1] = v * std::sin(th);
    vel[2] = -climb;
    a[0] = -v * w * std::sin(th);
    a[1] = v * w * std::cos(th);
    a[2] = 0.0;
    const double yaw = th;  // heading of the velocity
    q[0] = std::cos(yaw / 2);
    q[1] = 0.0;
    q[2] = 0.0;
    q[3] = std::sin(yaw / 2);
  }
};

// Specific force in body axes: R^T (a - g).
void specific_force(const double a[3], const double q[4], double g, double f[3]) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  const double R[3][3] = {{1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)},
                          {2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)},
                          {2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)}};
  const double an[3] = {a[0], a[1], a[2] - g};
  for (int i = 0; i < 3; ++i) f[i] = R[0][i] * an[0] + R[1][i] * an[1] + R[2][i] * an[2];
}

TEST(ekf_converges_and_gates) {
  ekf::Ekf9 e;
  const Flight fl;
  Lcg r(42);
  const double bias[3] = {0.15, -0.1, 0.05};
  const double dt = 1.0 / 112.0;
  double p[3], v[3], a[3], q[4], f[3];
  int spikes_rejected = 0, accepted = 0;
  double worst_late = 0.0;
  int k_gps = 0;
  for (int k = 0; k < 112 * 60; ++k) {
    const double t = k * dt;
    fl.at(t, p, v, a, q);
    specific_force(a, q, 9.80665, f);
    for (int i = 0; i < 3; ++i) f[i] += bias[i] + 0.02 * r.gauss();
    e.predict(q, f, dt);
    if (k % 11 == 0) {  // ~10 Hz GPS
      ++k_gps;
      double zp[3] = {p[0] + 1.0 * r.gauss(), p[1] + 1.0 * r.gauss(), p[2] + 2.0 * r.gauss()};
      const double zv[3] = {v[0] + 0.1 * r.gauss(), v[1] + 0.1 * r.gauss(), v[2] + 0.1 * r.gauss()};
      const bool spike = k_gps > 50 && k_gps % 40 == 0;
      if (spike) zp[0] += 25.0;
      const ekf::GpsResult res = e.update_gps(zp, zv, 1.0, 0.1);
      if (spike && res == ekf::GpsResult::RejectedSpike) ++spikes_rejected;
      if (res == ekf::GpsResult::Accepted) ++accepted;
    }
    if (k % 11 == 5) e.update_baro(-p[2] + 120.0 + 0.2 * r.gauss());
    if (t > 30.0) {
      const double* x = e.x();
      const double err = std::sqrt((x[0] - p[0]) * (x[0] - p[0]) + (x[1] - p[1]) * (x[1] - p[1]) +
                                   (x[2] - p[2]) * (x[2] - p[2]));
      worst_late = std::fmax(worst_late, err);
    }
  }
  CHECK(static_cast<uint32_t>(spikes_rejected) == e.stats().gps_rejected_spike);
  CHECK(spikes_rejected >= 10);
  CHECK(accepted > 500);
  CHECK(worst_late < 2.5);
  CHECK(e.stats().gps_reinit == 0);
  if (worst_late >= 2.5) std::printf("  worst position error after 30 s: %.2f m\n", worst_late);
}

TEST(ekf_mahalanobis_and_reinit) {
  ekf::Ekf9 e;
  const double q[4] = {1, 0, 0, 0};
  const double f[3] = {0, 0, -9.80665};
  const double zero[3] = {0, 0, 0};
  CHECK(e.update_gps(zero, zero, 0.5, 0.05) == ekf::GpsResult::Initialised);
  for (int k = 0; k < 112 * 20; ++k) {
    e.predict(q, f, 1.0 / 112);
    if (k % 11 == 0) e.update_gps(zero, zero, 0.5, 0.05);
  }
  // A 5 m jump passes the 15 m gate but not the Mahalanobis gate of a
  // converged filter told the fix is good to 0.5 m.
  const double jump[3] = {5.0, 0.0, 0.0};
  CHECK(e.update_gps(jump, zero, 0.5, 0.05) == ekf::GpsResult::RejectedMahalanobis);
  CHECK(e.last_mahalanobis2() > 14.16);
  // The same jump persisting: the filter re-initialises after 10 rejections.
  ekf::GpsResult last = ekf::GpsResult::Accepted;
  for (int i = 0; i < 9; ++i) last = e.update_gps(jump, zero, 0.5, 0.05);
  CHECK(last == ekf::GpsResult::Reinitialised);
  CHECK_NEAR(e.x()[0], 5.0, 1e-9);
  const double nan3[3] = {NAN, 0, 0};
  CHECK(e.update_gps(nan3, zero, 1.0, 0.1) == ekf::GpsResult::RejectedInvalid);
  CHECK(!e.predict(q, f, 0.0) && !e.predict(q, f, 2.0));
}

// ---------------------------------------------------------------- cores

struct Capture final : gimbal::ByteSink {
  uint8_t buf[1 << 16];
  size_t n = 0;
  void write(const uint8_t* d, size_t len) override {
    for (size_t i = 0; i < len && n < sizeof buf; ++i) buf[n++] = d[i];
  }
  bool contains(const char* s) const {
    const size_t m = std::strlen(s);
    for (size_t i = 0; i + m <= n; ++i)
      if (std::memcmp(buf + i, s, m) == 0) return true;
    return false;
  }
};

TEST(gimbal_core_loop) {
  gimbal::GimbalConfig cfg;
  cfg.feedback_version = 1;
  Capture cap;
  gimbal::GimbalCore core(cfg, cap);
  const char* cmds = "E0.5\nA-0.25\n";
  core.on_rx(reinterpret_cast<const uint8_t*>(cmds), std::strlen(cmds));
  // A crude plant: each axis integrates its Vq into velocity with damping.
  float ang[2] = {0.0f, 0.0f}, vel[2] = {0.0f, 0.0f};
  uint32_t now = 1000;
  int feedback = 0;
  for (int i = 0; i < ticks(4.0); ++i) {
    const gimbal::AxisMeasurement m[2] = {{ang[0], vel[0]}, {ang[1], vel[1]}};
    const gimbal::TickOutput o = core.tick(now, m);
    if (o.feedback_sent) ++feedback;
    for (int a = 0; a < 2; ++a) {
      const float acc = 20.0f * o.vq_v[a] - 5.0f * vel[a];
      vel[a] += acc * kTick * 1e-6f;
      ang[a] += vel[a] * kTick * 1e-6f;
    }
    now += kTick;
  }
  if (std::fabs(ang[0] - 0.5f) > 0.02f || std::fabs(ang[1] + 0.25f) > 0.02f)
    std::printf("  plant end: el %.4f az %.4f\n", ang[0], ang[1]);
  CHECK(feedback == ticks(4.0) / 10);
  CHECK(cap.n == static_cast<size_t>(feedback) * 21);
  CHECK_NEAR(ang[0], 0.5f, 0.02f);
  CHECK_NEAR(ang[1], -0.25f, 0.02f);
  CHECK(core.commands().stats().lines_ok == 2);
  // A spike disables elevation only (isolated) and prints a line and a dump.
  const gimbal::AxisMeasurement spike[2] = {{ang[0], 60.0f}, {ang[1], 0.0f}};
  const gimbal::TickOutput o = core.tick(now, spike);
  CHECK(!o.driven[0] && o.driven[1] && o.vq_v[0] == 0.0f);
  CHECK(o.events[0] == gimbal::FaultEvent::Spike);
  CHECK(cap.contains("SPIKE [E] #1\r\n=FAULT DUMP [E]: vel\tangle\tVq\r\n"));
  CHECK(cap.contains("60.000\t"));
  now += kTick;
  for (int i = 0; i < ticks(2.0); ++i) {
    const gimbal::AxisMeasurement m[2] = {{ang[0], 0.0f}, {ang[1], 0.0f}};
    core.tick(now, m);
    now += kTick;
  }
  CHECK(cap.contains("GLITCH [E]: recovered after 2000ms\r\n"));
  // Non-finite elevation readings: not driven meanwhile, and afterwards the
  // loop runs on finite values again (nothing non-finite kept in the notches
  // or the PI state).
  bool undriven = true, finite_after = true;
  for (int i = 0; i < 200; ++i) {
    const float bad = i < 5 ? NAN : ang[0];
    const gimbal::AxisMeasurement m[2] = {{bad, i < 5 ? NAN : 0.0f}, {ang[1], 0.0f}};
    const gimbal::TickOutput t = core.tick(now, m);
    if (i < 5) undriven = undriven && !t.driven[0] && t.vq_v[0] == 0.0f;
    if (i >= 5) finite_after = finite_after && t.driven[0] && std::isfinite(t.vq_v[0]);
    now += kTick;
  }
  CHECK(undriven);
  CHECK(finite_after);
  // Out-of-travel commands clamp to the limits.
  const char* far = "E45\n";
  core.on_rx(reinterpret_cast<const uint8_t*>(far), 4);
  CHECK(core.commanded_target(0) == cfg.travel_max_rad[0]);
}

TEST(beacon_core_frames) {
  beacon::BeaconConfig cfg;
  beacon::BeaconCore core(cfg);
  beacon::NavPvt p;
  p.lat_deg7 = 473977420;
  p.lon_deg7 = 85455940;
  p.height_hae_mm = 500000;
  p.height_msl_mm = 450000;
  p.h_acc_mm = 1500;
  p.s_acc_mms = 100;
  p.fix_type = 3;
  p.gnss_fix_ok = true;
  CHECK(core.on_gps(p) == ekf::GpsResult::Initialised);
  const beacon::Quat q{1, 0, 0, 0};
  const float f[3] = {0.0f, 0.0f, -9.80665f};
  uint8_t out[64];
  size_t n = core.on_imu(10, q, f, 1.0f / 112, out, sizeof out);
  CHECK(n == 56 && (out[51] & beacon::kV2FlagGpsFresh));
  n = core.on_imu(19, q, f, 1.0f / 112, out, sizeof out);
  CHECK(n == 56 && !(out[51] & beacon::kV2FlagGpsFresh));
  CHECK(core.frames_sent() == 2 && le16(out + 6) == 1);
  // 100 ms pattern, v1.
  beacon::BeaconConfig c1;
  c1.frame_version = 1;
  c1.frame_interval_ms = 100;
  beacon::BeaconCore b1(c1);
  int frames = 0;
  for (uint32_t t = 0; t < 1000; t += 9)
    if (b1.on_imu(t, q, f, 0.009f, out, sizeof out) == 34) ++frames;
  CHECK(frames == 10);
  CHECK(std::isfinite(beacon::pressure_altitude_m(101325.0)) &&
        std::fabs(beacon::pressure_altitude_m(101325.0)) < 1e-6);
  CHECK_NEAR(beacon::pressure_altitude_m(89874.6), 1000.0, 1.0);
}

}  // namespace

int main() {
  RUN(crc_check_value);
  RUN(beacon_v1_layout);
  RUN(beacon_v2_layout);
  RUN(beacon_quantisation);
  RUN(geodesy_known_values);
  RUN(geodesy_ned);
  RUN(command_lines);
  RUN(command_parser_stream);
  RUN(fixed_decimal_exact);
  RUN(feedback_frames);
  RUN(notch_response);
  RUN(slew_limiter);
  RUN(pid_antiwindup);
  RUN(text_line);
  RUN(fault_spike_hold_recover);
  RUN(fault_runaway_vs_glitch);
  RUN(fault_tier3);
  RUN(fault_isolation);
  RUN(fault_time_wrap);
  RUN(ekf_converges_and_gates);
  RUN(ekf_mahalanobis_and_reinit);
  RUN(gimbal_core_loop);
  RUN(beacon_core_frames);
  std::printf("%d passed, %d failed\n", g_passed, g_failed);
  return g_failed == 0 ? 0 : 1;
}
