// Exact WGS-84 conversions: geodetic <-> ECEF <-> local NED.
// Replaces the original's flat-earth conversion from the first fix (whose
// error grows with distance from the origin). Heights are above the WGS-84
// ellipsoid (NAV-PVT `height`), never above MSL.
#pragma once

namespace tfw {
namespace geo {

constexpr double kWgs84A = 6378137.0;                 // semi-major axis, m
constexpr double kWgs84F = 1.0 / 298.257223563;       // flattening
constexpr double kWgs84E2 = kWgs84F * (2.0 - kWgs84F);  // first eccentricity squared
constexpr double kDegToRad = 3.14159265358979323846 / 180.0;

struct Geodetic {
  double lat_rad;
  double lon_rad;
  double h_hae_m;
};

struct Vec3d {
  double x, y, z;
};

// ECEF metres.
Vec3d geodetic_to_ecef(const Geodetic& g);

// ECEF -> geodetic, iterated (Bowring's start, parametric-latitude
// refinement) to double precision: < 1e-9 m in height and < 1e-13 rad in
// latitude anywhere from the earth's centre region outwards past GEO.
Geodetic ecef_to_geodetic(const Vec3d& ecef);

// A local North-East-Down frame anchored at an origin.
class LocalNed {
 public:
  LocalNed() = default;
  explicit LocalNed(const Geodetic& origin) { set_origin(origin); }
  void set_origin(const Geodetic& origin);
  bool has_origin() const { return has_origin_; }
  const Geodetic& origin() const { return origin_; }

  Vec3d ecef_to_ned(const Vec3d& ecef) const;
  Vec3d ned_to_ecef(const Vec3d& ned) const;
  Vec3d geodetic_to_ned(const Geodetic& g) const { return ecef_to_ned(geodetic_to_ecef(g)); }
  Geodetic ned_to_geodetic(const Vec3d& ned) const { return ecef_to_geodetic(ned_to_ecef(ned)); }
  // Rotate a vector (no translation) ECEF <-> NED.
  Vec3d rotate_ecef_to_ned(const Vec3d& v) const;
  Vec3d rotate_ned_to_ecef(const Vec3d& v) const;

 private:
  Geodetic origin_{0.0, 0.0, 0.0};
  Vec3d origin_ecef_{0.0, 0.0, 0.0};
  double r_[3][3] = {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}};  // rows: N, E, D in ECEF
  bool has_origin_ = false;
};

}  // namespace geo
}  // namespace tfw
