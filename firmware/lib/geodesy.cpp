#include "geodesy.h"

#include <cmath>

namespace tfw {
namespace geo {

Vec3d geodetic_to_ecef(const Geodetic& g) {
  const double sl = std::sin(g.lat_rad), cl = std::cos(g.lat_rad);
  const double so = std::sin(g.lon_rad), co = std::cos(g.lon_rad);
  const double n = kWgs84A / std::sqrt(1.0 - kWgs84E2 * sl * sl);
  return Vec3d{(n + g.h_hae_m) * cl * co, (n + g.h_hae_m) * cl * so,
               (n * (1.0 - kWgs84E2) + g.h_hae_m) * sl};
}

Geodetic ecef_to_geodetic(const Vec3d& e) {
  const double b = kWgs84A * (1.0 - kWgs84F);
  const double ep2 = kWgs84E2 / (1.0 - kWgs84E2);  // second eccentricity squared
  const double p = std::sqrt(e.x * e.x + e.y * e.y);
  const double lon = std::atan2(e.y, e.x);
  if (p < 1e-9) {  // on the polar axis
    const double lat = e.z >= 0.0 ? 0.5 * 3.14159265358979323846 : -0.5 * 3.14159265358979323846;
    return Geodetic{lat, lon, std::fabs(e.z) - b};
  }
  // Bowring's parametric latitude as the start, then fixed-point refinement:
  // each pass multiplies the error by ~e^2-ish; 2 passes reach double precision
  // for terrestrial heights, the loop allows 6.
  double beta = std::atan2(e.z, (1.0 - kWgs84F) * p);
  double lat = 0.0;
  for (int i = 0; i < 6; ++i) {
    const double sb = std::sin(beta), cb = std::cos(beta);
    lat = std::atan2(e.z + ep2 * b * sb * sb * sb, p - kWgs84E2 * kWgs84A * cb * cb * cb);
    const double beta_new = std::atan2((1.0 - kWgs84F) * std::sin(lat), std::cos(lat));
    if (std::fabs(beta_new - beta) < 1e-15) {
      beta = beta_new;
      break;
    }
    beta = beta_new;
  }
  const double sl = std::sin(lat), cl = std::cos(lat);
  const double n = kWgs84A / std::sqrt(1.0 - kWgs84E2 * sl * sl);
  // Valid at every latitude (no 1/cos blow-up near the poles).
  const double h = p * cl + e.z * sl - kWgs84A * kWgs84A / n;
  return Geodetic{lat, lon, h};
}

void LocalNed::set_origin(const Geodetic& o) {
  origin_ = o;
  origin_ecef_ = geodetic_to_ecef(o);
  const double sl = std::sin(o.lat_rad), cl = std::cos(o.lat_rad);
  const double so = std::sin(o.lon_rad), co = std::cos(o.lon_rad);
  // North
  r_[0][0] = -sl * co;
  r_[0][1] = -sl * so;
  r_[0][2] = cl;
  // East
  r_[1][0] = -so;
  r_[1][1] = co;
  r_[1][2] = 0.0;
  // Down
  r_[2][0] = -cl * co;
  r_[2][1] = -cl * so;
  r_[2][2] = -sl;
  has_origin_ = true;
}

Vec3d LocalNed::rotate_ecef_to_ned(const Vec3d& v) const {
  return Vec3d{r_[0][0] * v.x + r_[0][1] * v.y + r_[0][2] * v.z,
               r_[1][0] * v.x + r_[1][1] * v.y + r_[1][2] * v.z,
               r_[2][0] * v.x + r_[2][1] * v.y + r_[2][2] * v.z};
}

Vec3d LocalNed::rotate_ned_to_ecef(const Vec3d& v) const {
  return Vec3d{r_[0][0] * v.x + r_[1][0] * v.y + r_[2][0] * v.z,
               r_[0][1] * v.x + r_[1][1] * v.y + r_[2][1] * v.z,
               r_[0][2] * v.x + r_[1][2] * v.y + r_[2][2] * v.z};
}

Vec3d LocalNed::ecef_to_ned(const Vec3d& e) const {
  return rotate_ecef_to_ned(
      Vec3d{e.x - origin_ecef_.x, e.y - origin_ecef_.y, e.z - origin_ecef_.z});
}

Vec3d LocalNed::ned_to_ecef(const Vec3d& ned) const {
  const Vec3d d = rotate_ned_to_ecef(ned);
  return Vec3d{origin_ecef_.x + d.x, origin_ecef_.y + d.y, origin_ecef_.z + d.z};
}

}  // namespace geo
}  // namespace tfw
