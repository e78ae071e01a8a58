"""Frames and transforms: MapFrame (map frame <-> WGS84 via pyproj) and SE2/SE3 named ``dst_T_src``.

A transform ``map_T_ego`` maps points given in the ego frame into the map frame:
``p_map = map_T_ego.apply(p_ego)``; ``a_T_c = a_T_b.compose(b_T_c)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from mapcheck.errors import GeoError
from mapcheck.typing import FloatArray

if TYPE_CHECKING:
    import pyproj

_MGRS_LETTERS = "ABCDEFGHJKLMNPQRSTUVWXYZ"  # no I, no O
_MGRS_ROW_LETTERS = "ABCDEFGHJKLMNPQRSTUV"  # 20 row letters
_MGRS_BANDS = "CDEFGHJKLMNPQRSTUVWX"  # 8-degree latitude bands from 80S


def _tmerc(lat_deg: float, lon_deg: float) -> str:
    return (
        f"+proj=tmerc +lat_0={lat_deg:.9f} +lon_0={lon_deg:.9f} +k=1 +x_0=0 +y_0=0 "
        "+ellps=WGS84 +towgs84=0,0,0 +units=m +no_defs +type=crs"
    )


# _tmerc's projection without pyproj: Krüger's series in n to n^6 (Karney 2011, eqs. 7-11, 35; the series PROJ
# evaluates) on WGS84; alpha_j (Karney's eq. 35 at WGS84's n) and the rectifying radius A are checked in the tests.
_E, _RECT_RADIUS_M = 0.08181919084262149, 6367449.145823415
_ALPHA = (8.377318206244698e-04, 7.608527773572307e-07, 1.1976455033294527e-09, 2.4291706072013587e-12,
          5.711757677865804e-15, 1.4911177312583895e-17)
_FAST_MAX_LAT_RAD, _FAST_MAX_DLON_RAD = math.radians(85.0), math.radians(10.0)  # beyond either: pyproj


def _tmerc_fwd(lonlat: FloatArray, frame: MapFrame) -> FloatArray | None:
    """(N, 2) x, y of (N, 2) lon, lat in a transverse_mercator() frame; None for another CRS or outside the domain."""
    if frame.origin_lat is None or frame.origin_lon is None or frame.crs != _tmerc(frame.origin_lat, frame.origin_lon):
        return None
    # As PROJ: the origin's digits in the CRS; radians first, then the central meridian off. The last row: the origin.
    lam = np.append(np.radians(lonlat[:, 0]) - math.radians(float(f"{frame.origin_lon:.9f}")), 0.0)
    phi = np.radians(np.append(lonlat[:, 1], float(f"{frame.origin_lat:.9f}")))
    if not ((np.abs(phi) <= _FAST_MAX_LAT_RAD).all() and (np.abs(lam) <= _FAST_MAX_DLON_RAD).all()):  # NaN: False
        return None
    sig = np.sinh(_E * np.arctanh(_E * np.sin(phi)))
    taup = np.tan(phi) * np.hypot(1.0, sig) - sig / np.cos(phi)  # tangent of the conformal latitude
    zeta = np.arctan2(taup, np.cos(lam)) + 1j * np.arcsinh(np.sin(lam) / np.hypot(taup, np.cos(lam)))  # xi' + i eta'
    zeta = zeta + np.asarray(_ALPHA) @ np.sin(np.arange(2.0, 13.0, 2.0)[:, None] * zeta)  # sum_j alpha_j sin(2j zeta')
    return np.column_stack([_RECT_RADIUS_M * zeta.imag[:-1], _RECT_RADIUS_M * (zeta.real[:-1] - zeta.real[-1])])


def mgrs_square_origin(code: str) -> tuple[int, bool, float, float]:
    """UTM zone, hemisphere (north?), easting and northing in metres of an MGRS 100 km square, e.g. 54SVE."""
    c = code.strip().upper()
    digits = "".join(ch for ch in c[:2] if ch.isdigit())
    if not digits or len(c) < len(digits) + 3:
        raise GeoError(f"invalid MGRS grid square {code!r}", hint="expected e.g. '54SVE'")
    zone = int(digits)
    band, col, row = c[len(digits)], c[len(digits) + 1], c[len(digits) + 2]
    if not 1 <= zone <= 60 or band not in _MGRS_BANDS or col not in _MGRS_LETTERS or row not in _MGRS_ROW_LETTERS:
        raise GeoError(f"invalid MGRS grid square {code!r}", hint="expected e.g. '54SVE'")
    set_idx = (zone - 1) % 3  # column letters: A-H, J-R, S-Z
    col_idx = _MGRS_LETTERS.index(col) - 8 * set_idx
    if not 0 <= col_idx < 8:
        raise GeoError(f"MGRS column letter {col!r} does not exist in zone {zone}", where=code)
    easting = (col_idx + 1) * 100_000.0
    row_idx = (_MGRS_ROW_LETTERS.index(row) - (5 if zone % 2 == 0 else 0)) % 20
    north = band >= "N"
    band_lat = -80.0 + 8.0 * _MGRS_BANDS.index(band)
    import pyproj
    utm = pyproj.Transformer.from_crs("EPSG:4326", _utm_crs(zone, north), always_xy=True)
    lon_mid = -180.0 + 6.0 * zone - 3.0
    _, band_min_n = utm.transform(lon_mid, band_lat)
    northing = row_idx * 100_000.0
    while northing + 100_000.0 <= band_min_n:
        northing += 2_000_000.0
    return zone, north, easting, northing


def _utm_crs(zone: int, north: bool) -> str:
    return f"+proj=utm +zone={zone} {'' if north else '+south '}+ellps=WGS84 +units=m +no_defs +type=crs"


@dataclass(frozen=True)
class MapFrame:
    """A local metric map frame and its link to WGS84.

    ``crs`` is a PROJ string of the map frame itself (map-frame x, y are that CRS's easting, northing), or
    ``None`` for a purely local map whose georeference is unknown.
    """

    crs: str | None
    origin_lat: float | None = None
    origin_lon: float | None = None
    kind: str = "tmerc"  # tmerc | mgrs | local | custom
    mgrs_code: str | None = None
    _cache: dict[str, pyproj.Transformer] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def transverse_mercator(cls, lat_deg: float, lon_deg: float) -> MapFrame:
        """A transverse Mercator frame tangent at (lat, lon): metric, near-conformal over +-10 km."""
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)) or abs(lat_deg) > 85 or abs(lon_deg) > 180:
            raise GeoError(f"invalid map origin lat={lat_deg}, lon={lon_deg}", hint="pass --origin LAT,LON")
        return cls(crs=_tmerc(lat_deg, lon_deg), origin_lat=lat_deg, origin_lon=lon_deg, kind="tmerc")

    @classmethod
    def mgrs(cls, code: str) -> MapFrame:
        """Autoware's MGRS frame: UTM coordinates relative to the 100 km square's south-west corner."""
        zone, north, e0, n0 = mgrs_square_origin(code)
        # UTM as tmerc with the false origin shifted so map x, y = easting/northing minus the square's corner.
        crs = _utm_shifted(zone, north, e0, n0)
        frame = cls(crs=crs, kind="mgrs", mgrs_code=code.strip().upper())
        lon, lat = frame.to_wgs84(np.array([[50_000.0, 50_000.0]]))[0]
        return cls(crs=crs, origin_lat=float(lat), origin_lon=float(lon), kind="mgrs", mgrs_code=frame.mgrs_code)

    @classmethod
    def local(cls, crs: str | None = None) -> MapFrame:
        """A local frame; georeferenced only when a CRS (``--local-crs``) is given."""
        if crs is not None:
            import pyproj
            try:
                pyproj.CRS.from_user_input(crs)
            except pyproj.exceptions.CRSError as exc:
                raise GeoError(f"invalid --local-crs {crs!r}: {exc}", hint="pass a PROJ string or EPSG code") from exc
        return cls(crs=crs, kind="local" if crs is None else "custom")

    @property
    def georeferenced(self) -> bool:
        """True when map coordinates can be converted to WGS84."""
        return self.crs is not None

    def _transformer(self, direction: str) -> pyproj.Transformer:
        if self.crs is None:
            raise GeoError(
                "the map has only local coordinates, so no WGS84 output can be made",
                hint="pass --local-crs CRS (a PROJ string or EPSG code of the map frame)",
            )
        t = self._cache.get(direction)
        if t is None:
            import pyproj
            if direction == "fwd":
                t = pyproj.Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
            else:
                t = pyproj.Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True)
            self._cache[direction] = t
        return t

    def from_wgs84(self, lonlat: FloatArray) -> FloatArray:
        """(N, 2) lon, lat in degrees -> (N, 2) map x, y in metres."""
        ll = np.asarray(lonlat, dtype=np.float64).reshape(-1, 2)
        fast = _tmerc_fwd(ll, self)  # a transverse_mercator() frame: in numpy, without importing pyproj
        if fast is not None:
            return fast
        x, y = self._transformer("fwd").transform(ll[:, 0], ll[:, 1])
        return np.column_stack([x, y]).astype(np.float64)

    def to_wgs84(self, xy_m: FloatArray) -> FloatArray:
        """(N, 2) map x, y in metres -> (N, 2) lon, lat in degrees."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        lon, lat = self._transformer("inv").transform(xy[:, 0], xy[:, 1])
        return np.column_stack([lon, lat]).astype(np.float64)

    def describe(self) -> dict[str, object]:
        """JSON-ready facts about the frame."""
        return {
            "kind": self.kind,
            "crs": self.crs,
            "origin": None if self.origin_lat is None else {"lat": self.origin_lat, "lon": self.origin_lon},
            "mgrs_code": self.mgrs_code,
        }


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class SE2:
    """A planar rigid transform ``dst_T_src``: rotation by ``yaw_rad`` then translation (x_m, y_m)."""

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.x_m, self.y_m, self.yaw_rad)):
            raise GeoError(f"non-finite SE2 ({self.x_m}, {self.y_m}, {self.yaw_rad})")

    @property
    def matrix(self) -> FloatArray:
        """The 3x3 homogeneous matrix."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s, self.x_m], [s, c, self.y_m], [0.0, 0.0, 1.0]])

    def compose(self, other: SE2) -> SE2:
        """``self * other``: with self = a_T_b and other = b_T_c, returns a_T_c."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return SE2(
            self.x_m + c * other.x_m - s * other.y_m,
            self.y_m + s * other.x_m + c * other.y_m,
            _wrap(self.yaw_rad + other.yaw_rad),
        )

    def inverse(self) -> SE2:
        """src_T_dst."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return SE2(-(c * self.x_m + s * self.y_m), -(-s * self.x_m + c * self.y_m), _wrap(-self.yaw_rad))

    def apply(self, points: FloatArray) -> FloatArray:
        """Transform (N, 2) points (extra columns beyond 2 pass through unchanged)."""
        p = np.asarray(points, dtype=np.float64)
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        out = p.copy()
        out[..., 0] = c * p[..., 0] - s * p[..., 1] + self.x_m
        out[..., 1] = s * p[..., 0] + c * p[..., 1] + self.y_m
        return out

    def interpolate(self, other: SE2, t: float) -> SE2:
        """Linear in translation, shortest-arc in yaw; t=0 gives self, t=1 gives other."""
        dyaw = _wrap(other.yaw_rad - self.yaw_rad)
        return SE2(
            self.x_m + t * (other.x_m - self.x_m),
            self.y_m + t * (other.y_m - self.y_m),
            _wrap(self.yaw_rad + t * dyaw),
        )


def quat_to_matrix(qx: float, qy: float, qz: float, qw: float) -> FloatArray:
    """Unit quaternion (x, y, z, w) -> 3x3 rotation matrix; the quaternion is normalized first."""
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not math.isfinite(n) or n < 1e-9:
        raise GeoError(f"invalid quaternion ({qx}, {qy}, {qz}, {qw})", hint="check the pose source")
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: FloatArray) -> tuple[float, float, float, float]:
    """3x3 rotation matrix -> unit quaternion (x, y, z, w) with w >= 0."""
    m = np.asarray(r, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return float(x), float(y), float(z), float(w)


_EYE3 = np.eye(3)


@dataclass(frozen=True)
class SE3:
    """A rigid transform ``dst_T_src`` in 3-D: ``p_dst = rotation @ p_src + translation``."""

    rotation: FloatArray = field(default_factory=lambda: np.eye(3))
    translation: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation, dtype=np.float64).reshape(3)
        if r.shape != (3, 3) or not np.isfinite(r).all() or not np.isfinite(t).all():
            raise GeoError("invalid SE3: rotation must be a finite 3x3 and translation a finite 3-vector")
        # Orthonormal with det +1; written out because np.allclose and np.linalg.det cost ~0.1 ms per pose.
        if float(np.abs(r @ r.T - _EYE3).max()) > 1e-6 or float(np.dot(r[0], np.cross(r[1], r[2]))) < 0:
            raise GeoError("invalid SE3: rotation is not orthonormal", hint="normalize the quaternion")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)

    @classmethod
    def _trusted(cls, rotation: FloatArray, translation: FloatArray) -> SE3:
        """Build from parts already known to be valid (products and inverses of valid transforms)."""
        out = object.__new__(cls)
        object.__setattr__(out, "rotation", rotation)
        object.__setattr__(out, "translation", translation)
        return out

    @classmethod
    def from_quat(cls, translation: tuple[float, float, float], quat_xyzw: tuple[float, float, float, float]) -> SE3:
        """From a translation and a quaternion (x, y, z, w)."""
        t = np.asarray(translation, dtype=np.float64).reshape(3)
        if not np.isfinite(t).all():
            raise GeoError("invalid SE3: translation must be a finite 3-vector")
        return cls._trusted(quat_to_matrix(*quat_xyzw), t)  # a normalized quaternion's matrix is orthonormal

    @classmethod
    def from_se2(cls, pose: SE2, z_m: float = 0.0) -> SE3:
        """Lift a planar transform (rotation about z)."""
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        return cls(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([pose.x_m, pose.y_m, z_m]))

    @property
    def quat_xyzw(self) -> tuple[float, float, float, float]:
        """The rotation as a unit quaternion (x, y, z, w)."""
        return matrix_to_quat(self.rotation)

    @cached_property
    def matrix(self) -> FloatArray:
        """The 4x4 homogeneous matrix."""
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    @property
    def yaw_rad(self) -> float:
        """Heading of the source x axis in the destination frame."""
        return math.atan2(float(self.rotation[1, 0]), float(self.rotation[0, 0]))

    def to_se2(self) -> SE2:
        """Project onto the ground plane (x, y, yaw)."""
        return SE2(float(self.translation[0]), float(self.translation[1]), self.yaw_rad)

    def compose(self, other: SE3) -> SE3:
        """With self = a_T_b and other = b_T_c, returns a_T_c."""
        return SE3._trusted(self.rotation @ other.rotation, self.rotation @ other.translation + self.translation)

    def inverse(self) -> SE3:
        """src_T_dst."""
        rt = self.rotation.T
        return SE3._trusted(rt, -rt @ self.translation)

    def apply(self, points: FloatArray) -> FloatArray:
        """Transform (N, 3) points."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return p @ self.rotation.T + self.translation

    def interpolate(self, other: SE3, t: float) -> SE3:
        """Linear in translation, spherical-linear in rotation; t=0 gives self, t=1 gives other."""
        q0 = np.array(self.quat_xyzw)
        q1 = np.array(other.quat_xyzw)
        dot = float(np.dot(q0, q1))
        if dot < 0:
            q1, dot = -q1, -dot
        if dot > 0.9995:
            q = q0 + t * (q1 - q0)
        else:
            theta = math.acos(min(1.0, dot))
            q = (math.sin((1 - t) * theta) * q0 + math.sin(t * theta) * q1) / math.sin(theta)
        q = q / np.linalg.norm(q)
        trans = self.translation + t * (other.translation - self.translation)
        return SE3(quat_to_matrix(*(float(v) for v in q)), trans)


def mgrs_square_of(lat_deg: float, lon_deg: float) -> str:
    """The MGRS 100 km grid square (e.g. '54SVE') that contains a WGS84 point (standard UTM zones)."""
    if not -80.0 <= lat_deg < 84.0:
        raise GeoError(f"latitude {lat_deg} is outside the MGRS/UTM range")
    zone = int((lon_deg + 180.0) // 6.0) % 60 + 1
    band = _MGRS_BANDS[min(int((lat_deg + 80.0) // 8.0), len(_MGRS_BANDS) - 1)]
    north = lat_deg >= 0
    import pyproj
    utm = pyproj.Transformer.from_crs("EPSG:4326", _utm_crs(zone, north), always_xy=True)
    e, n = utm.transform(lon_deg, lat_deg)
    col = _MGRS_LETTERS[8 * ((zone - 1) % 3) + int(e // 100_000) - 1]
    row = _MGRS_ROW_LETTERS[(int(n // 100_000) + (5 if zone % 2 == 0 else 0)) % 20]
    return f"{zone:02d}{band}{col}{row}"


def utm_offset_frame(lat_deg: float, lon_deg: float) -> MapFrame:
    """Autoware's LocalCartesianUTM: UTM coordinates minus those of the origin."""
    zone = int((lon_deg + 180.0) // 6.0) % 60 + 1
    north = lat_deg >= 0
    import pyproj
    e, n = pyproj.Transformer.from_crs("EPSG:4326", _utm_crs(zone, north), always_xy=True).transform(lon_deg, lat_deg)
    return MapFrame(crs=_utm_shifted(zone, north, e, n), origin_lat=lat_deg, origin_lon=lon_deg, kind="utm_offset")


def _utm_shifted(zone: int, north: bool, easting0_m: float, northing0_m: float) -> str:
    """UTM zone as a tmerc PROJ string whose (0, 0) is at UTM (easting0, northing0)."""
    lon0 = -183.0 + 6.0 * zone
    x0 = 500_000.0 - easting0_m
    y0 = (0.0 if north else 10_000_000.0) - northing0_m
    return (
        f"+proj=tmerc +lat_0=0 +lon_0={lon0:.1f} +k=0.9996 +x_0={x0:.4f} +y_0={y0:.4f} "
        "+ellps=WGS84 +towgs84=0,0,0 +units=m +no_defs +type=crs"
    )
