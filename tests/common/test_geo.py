"""WGS84 and NED to the scenario's frame (x east, y north, z up).

Reference numbers: the WGS84 ellipsoid (a = 6,378,137 m, e^2 = 6.69437999014e-3, NIMA
TR8350.2) and the lengths of one degree it gives, as tabulated e.g. in the Wikipedia
article "Latitude" (length of a degree): latitude 110.574 km at the equator, 111.132 km
at 45 deg, 111.412 km at 60 deg; longitude 111.320 km, 78.847 km, 55.800 km."""

import math

import pytest

from uavris_common.geo import LocalFrame, radii_of_curvature_m


@pytest.mark.parametrize("lat,deg_lat_km,deg_lon_km", [(0.0, 110.574, 111.320),
                                                       (45.0, 111.132, 78.847),
                                                       (60.0, 111.412, 55.800)])
def test_one_degree_is_the_tabulated_length(lat, deg_lat_km, deg_lon_km):
    m, n = radii_of_curvature_m(lat)
    assert math.radians(1) * m / 1e3 == pytest.approx(deg_lat_km, abs=0.002)
    assert math.radians(1) * n * math.cos(math.radians(lat)) / 1e3 == \
        pytest.approx(deg_lon_km, abs=0.002)


def test_equator_radii_are_the_ellipsoids():
    m, n = radii_of_curvature_m(0.0)
    assert n == pytest.approx(6_378_137.0)
    assert m == pytest.approx(6_378_137.0 * (1 - 6.69437999014e-3))  # a (1 - e^2)


def test_small_offsets_near_helsinki():
    f = LocalFrame(60.0, 25.0, 10.0)
    x, y, z = f.from_wgs84(60.001, 25.002, 55.0)
    assert y == pytest.approx(111.412, abs=0.01)  # 0.001 deg of latitude at 60 deg
    assert x == pytest.approx(2 * 55.800, abs=0.01)  # 0.002 deg of longitude
    assert z == 45.0
    back = f.to_wgs84(x, y, z)
    assert back == pytest.approx((60.001, 25.002, 55.0), abs=1e-9)


def test_ned_is_north_east_down_of_the_home():
    f = LocalFrame(ned_origin_m=(100.0, 200.0, 5.0))
    assert f.from_ned(10.0, 20.0, -50.0) == (120.0, 210.0, 55.0)
    assert f.to_ned(120.0, 210.0, 55.0) == (10.0, 20.0, -50.0)


def test_bad_frames_say_what_is_wrong():
    with pytest.raises(ValueError, match="both"):
        LocalFrame(origin_lat_deg=60.0)
    with pytest.raises(ValueError, match="origin_lat_deg"):
        LocalFrame(95.0, 0.0)
    with pytest.raises(ValueError, match="no WGS84 origin"):
        LocalFrame().from_wgs84(1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="finite"):
        LocalFrame(ned_origin_m=(0.0, math.nan, 0.0))
