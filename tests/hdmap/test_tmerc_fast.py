"""MapFrame.transverse_mercator's numpy projection (Krüger's series) against pyproj, and where it is not used."""

from __future__ import annotations

import os
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pyproj
import pytest

from mapcheck import geo
from mapcheck.geo import MapFrame
from mapcheck.hdmap.frames import _bbox_frame, _float
from mapcheck.hdmap.osm import parse_osm

ROOT = Path(__file__).resolve().parents[2]
AGREE_M = 1e-6  # Krüger's series to n^6 and PROJ's agree to ~1e-8 m; a wrong coefficient shows at 1e-5 m and more


def _realdata() -> Path:
    env = os.environ.get("MAPCHECK_REALDATA")
    return Path(env) if env else ROOT.parent / "shared" / "realdata"


REAL_MAPS = sorted(
    [*(_realdata() / "maps").glob("*.osm"), *(_realdata() / "maps" / "train").glob("*.osm"),
     *(ROOT / "maps").glob("*/lanelet2_map.osm")]
)


def _pyproj_xy(frame: MapFrame, lonlat: np.ndarray) -> np.ndarray:
    assert frame.crs is not None
    t = pyproj.Transformer.from_crs("EPSG:4326", frame.crs, always_xy=True)
    x, y = t.transform(lonlat[:, 0], lonlat[:, 1])
    return np.column_stack([x, y])


def test_series_constants_are_karneys_at_wgs84() -> None:
    f = Fraction(1) / Fraction(298.257223563)
    n = f / (2 - f)
    rows = [  # Karney (2011), eq. 35: alpha_j as polynomials in n, from n^j to n^6
        [Fraction(1, 2), Fraction(-2, 3), Fraction(5, 16), Fraction(41, 180), Fraction(-127, 288),
         Fraction(7891, 37800)],
        [Fraction(13, 48), Fraction(-3, 5), Fraction(557, 1440), Fraction(281, 630), Fraction(-1983433, 1935360)],
        [Fraction(61, 240), Fraction(-103, 140), Fraction(15061, 26880), Fraction(167603, 181440)],
        [Fraction(49561, 161280), Fraction(-179, 168), Fraction(6601661, 7257600)],
        [Fraction(34729, 80640), Fraction(-3418889, 1995840)],
        [Fraction(212378941, 319334400)],
    ]
    alpha = [float(sum(c * n**k for k, c in enumerate(row, start=j))) for j, row in enumerate(rows, start=1)]
    assert np.allclose(geo._ALPHA, alpha, rtol=1e-15, atol=0)
    radius = 6378137 / (1 + n) * (1 + n**2 / 4 + n**4 / 64 + n**6 / 256)
    assert geo._RECT_RADIUS_M == pytest.approx(float(radius), rel=1e-15)
    assert geo._E == pytest.approx(float(f * (2 - f)) ** 0.5, rel=1e-15)


@pytest.mark.parametrize("lat0", [-84.9, -33.9, -0.002, 0.0, 35.6, 49.006, 58.4, 84.9])
@pytest.mark.parametrize("lon0", [-179.9, -80.58, 0.0, 8.435, 179.99])
def test_agrees_with_pyproj_within_10_degrees_of_the_meridian(lat0: float, lon0: float) -> None:
    rng = np.random.default_rng(7)
    frame = MapFrame.transverse_mercator(lat0, lon0)
    for span in (0.02, 1.0, 9.99):  # 2 km to 1100 km from the origin
        ll = np.column_stack([lon0 + rng.uniform(-span, span, 300), np.clip(lat0 + rng.uniform(-span, span, 300),
                                                                              -85, 85)])
        assert np.abs(frame.from_wgs84(ll) - _pyproj_xy(frame, ll)).max() < AGREE_M


@pytest.mark.parametrize("path", REAL_MAPS, ids=lambda p: p.parent.name if p.name == "lanelet2_map.osm" else p.stem)
def test_agrees_with_pyproj_on_the_real_maps(path: Path) -> None:
    osm = parse_osm(path)
    nodes = [n for n in osm.nodes.values() if _float(n.lat) is not None and _float(n.lon) is not None]
    if not nodes:
        pytest.skip("no lat/lon")
    ll = np.array([(float(n.lon), float(n.lat)) for n in nodes])
    frame = _bbox_frame(nodes, path)  # the frame a lat/lon-only map is read in
    assert np.abs(frame.from_wgs84(ll) - _pyproj_xy(frame, ll)).max() < AGREE_M


def test_the_real_maps_are_there_when_the_data_folder_is() -> None:
    if not (_realdata() / "maps").is_dir():
        pytest.skip("no real data folder")
    assert len(REAL_MAPS) >= 10


def test_origin_is_zero_and_the_crs_string_is_unchanged() -> None:
    frame = MapFrame.transverse_mercator(49.00612345678, 8.4351234567)
    assert frame.crs == geo._tmerc(49.00612345678, 8.4351234567)
    # The origin as the CRS string has it (9 decimals), as PROJ reads it.
    xy = frame.from_wgs84(np.array([[8.435123457, 49.006123457]]))
    assert np.abs(xy).max() == 0.0


@pytest.mark.parametrize(
    "lonlat",
    [[[8.4, 49.0], [30.0, 49.0]], [[8.4, 49.0], [8.4, 89.0]], [[8.4, 49.0], [np.nan, 49.0]], [[-171.0, 10.0]]],
    ids=["far_east", "near_pole", "nan", "across_the_antimeridian"],
)
def test_outside_the_checked_domain_pyproj_answers(lonlat: list[list[float]]) -> None:
    frame = MapFrame.transverse_mercator(49.0 if len(lonlat) > 1 else 10.0, 8.4 if len(lonlat) > 1 else 179.0)
    ll = np.array(lonlat)
    got, want = frame.from_wgs84(ll), _pyproj_xy(frame, ll)
    assert np.array_equal(np.isfinite(got), np.isfinite(want))
    assert np.array_equal(got[np.isfinite(got)], want[np.isfinite(want)])


def test_other_frames_are_pyprojs() -> None:
    crs = geo._tmerc(49.0, 8.4).replace("+k=1 ", "+k=0.9996 ")
    frame = MapFrame(crs=crs, origin_lat=49.0, origin_lon=8.4, kind="tmerc")  # not _tmerc(origin): no fast path
    ll = np.array([[8.41, 49.01]])
    assert np.array_equal(frame.from_wgs84(ll), _pyproj_xy(frame, ll))
    mgrs = MapFrame.mgrs("54SVE")
    ll = np.array([[139.93366161080428, 35.90327302735748]])
    assert np.array_equal(mgrs.from_wgs84(ll), _pyproj_xy(mgrs, ll))


def test_the_fast_path_imports_no_pyproj() -> None:
    code = (
        "import sys, numpy as np; from mapcheck.geo import MapFrame; "
        "f = MapFrame.transverse_mercator(49.0, 8.4); f.from_wgs84(np.array([[8.41, 49.01]])); "
        "print('pyproj' in sys.modules)"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False"
