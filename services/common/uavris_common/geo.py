"""From a vehicle's frames to the scenario's: WGS84 and MAVLink's local NED to local ENU.

The scenario is a local metric frame: x east, y north, z up (altitude above ground), in
metres, the area spanning ``[0, width] x [0, depth]``. A real vehicle reports either
WGS84 latitude/longitude/altitude (MAVLink GLOBAL_POSITION_INT) or metres north, east
and down of its EKF origin (LOCAL_POSITION_NED). :class:`LocalFrame` maps both, given
where the scenario's origin is:

* ``origin_lat_deg`` / ``origin_lon_deg`` / ``origin_alt_m``: the WGS84 point of the
  scenario's (0, 0, 0);
* ``ned_origin_m``: the scenario coordinates of the vehicle's NED origin (its home).

WGS84 to local uses the ellipsoid's radii of curvature at the origin (a local tangent
plane): over the ~1 km of a UMi-AV scenario the error is below a centimetre, far below
a GNSS fix's (metres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# WGS84 (NIMA TR8350.2): semi-major axis and first eccentricity squared
WGS84_A_M = 6_378_137.0
WGS84_E2 = 6.69437999014e-3


def radii_of_curvature_m(lat_deg: float) -> tuple[float, float]:
    """(meridian M, prime vertical N) radii of curvature of WGS84 at ``lat_deg``."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - WGS84_E2 * s * s)
    return WGS84_A_M * (1.0 - WGS84_E2) / w**3, WGS84_A_M / w


@dataclass(frozen=True)
class LocalFrame:
    """Where the scenario's frame sits (see the module docstring)."""

    origin_lat_deg: float | None = None
    origin_lon_deg: float | None = None
    origin_alt_m: float = 0.0
    ned_origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if (self.origin_lat_deg is None) != (self.origin_lon_deg is None):
            raise ValueError("give both origin_lat_deg and origin_lon_deg, or neither")
        if self.origin_lat_deg is not None and not -90.0 < self.origin_lat_deg < 90.0:
            raise ValueError(f"origin_lat_deg must be in (-90, 90), got {self.origin_lat_deg}")
        if self.origin_lon_deg is not None and not -180.0 <= self.origin_lon_deg <= 180.0:
            raise ValueError(f"origin_lon_deg must be in [-180, 180], got "
                             f"{self.origin_lon_deg}")
        for v in (self.origin_alt_m, *self.ned_origin_m):
            if not math.isfinite(v):
                raise ValueError(f"frame offsets must be finite, got {v}")

    @property
    def has_geodetic_origin(self) -> bool:
        return self.origin_lat_deg is not None

    def from_wgs84(self, lat_deg: float, lon_deg: float, alt_m: float
                   ) -> tuple[float, float, float]:
        """Scenario (x east, y north, z up) of a WGS84 point (altitude above the ellipsoid
        or MSL, in the same datum as ``origin_alt_m``)."""
        if not self.has_geodetic_origin:
            raise ValueError("this frame has no WGS84 origin (--origin LAT,LON[,ALT])")
        m, n = radii_of_curvature_m(self.origin_lat_deg)
        dlat = math.radians(lat_deg - self.origin_lat_deg)
        dlon = math.radians((lon_deg - self.origin_lon_deg + 180.0) % 360.0 - 180.0)
        return (dlon * n * math.cos(math.radians(self.origin_lat_deg)), dlat * m,
                alt_m - self.origin_alt_m)

    def to_wgs84(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
        """The inverse of :meth:`from_wgs84`."""
        if not self.has_geodetic_origin:
            raise ValueError("this frame has no WGS84 origin (--origin LAT,LON[,ALT])")
        m, n = radii_of_curvature_m(self.origin_lat_deg)
        lat = self.origin_lat_deg + math.degrees(y_m / m)
        lon = self.origin_lon_deg + math.degrees(
            x_m / (n * math.cos(math.radians(self.origin_lat_deg))))
        return lat, (lon + 180.0) % 360.0 - 180.0, z_m + self.origin_alt_m

    def from_ned(self, north_m: float, east_m: float, down_m: float
                 ) -> tuple[float, float, float]:
        """Scenario coordinates of a point ``north/east/down`` of the NED origin."""
        ox, oy, oz = self.ned_origin_m
        return ox + east_m, oy + north_m, oz - down_m

    def to_ned(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
        """NED (north, east, down) of a scenario point, relative to the NED origin."""
        ox, oy, oz = self.ned_origin_m
        return y_m - oy, x_m - ox, oz - z_m
