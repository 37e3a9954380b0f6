"""The one mapping between grid cells, local NED metres and latitude/longitude.

Cells as in :mod:`common.grid` (``row`` southwards, ``col`` eastwards); local NED in metres
from the centre of the home cell, on the ground (altitude above home is ``-down``);
latitude/longitude in degrees, flat-earth around home. Every conversion in tde goes
through :class:`GeoFrame`, in both directions; the convention and its bounds are in
``docs/vehicle.md``, "Grid cells, local NED, latitude/longitude". Pure: no I/O, no
transport imports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.errors import TdeError
from common.grid import Cell

#: Sphere radius of the flat-earth approximation, metres (WGS-84 equatorial radius).
EARTH_RADIUS_M = 6_378_137.0

#: Default home: the Georgia Tech campus, Atlanta (degrees, metres above mean sea level).
DEFAULT_HOME_LAT_DEG = 33.7756
DEFAULT_HOME_LON_DEG = -84.3963
DEFAULT_HOME_ALT_AMSL_M = 290.0

#: Largest side of the map, metres (``rows * cell_size_m`` and ``cols * cell_size_m``).
MAX_MAP_EXTENT_M = 100_000.0
#: Range of the home ground altitude, metres above mean sea level.
MIN_HOME_ALT_AMSL_M = -1000.0
MAX_HOME_ALT_AMSL_M = 10_000.0


class GeoError(TdeError, ValueError):
    """A geographic frame is invalid; the message names the field."""


@dataclass(frozen=True, kw_only=True)
class GeoFrame:
    """Where the grid map lies on the Earth.

    ``map_shape`` is ``(height, width)`` in cells, ``home_cell`` is ``(row, col)``,
    ``cell_size_m`` is the side of a cell in metres, ``home_lat_deg`` and
    ``home_lon_deg`` are the home cell centre in degrees, ``home_alt_amsl_m`` is
    the ground altitude at home above mean sea level, in metres. :class:`GeoError`
    unless the map spans at most :data:`MAX_MAP_EXTENT_M` along each axis, the home
    latitude lies in [-80, 80] degrees and the home altitude in
    [:data:`MIN_HOME_ALT_AMSL_M`, :data:`MAX_HOME_ALT_AMSL_M`].
    """

    map_shape: tuple[int, int] = (64, 64)
    home_cell: Cell = (0, 0)
    cell_size_m: float = 5.0
    home_lat_deg: float = DEFAULT_HOME_LAT_DEG
    home_lon_deg: float = DEFAULT_HOME_LON_DEG
    home_alt_amsl_m: float = DEFAULT_HOME_ALT_AMSL_M

    def __post_init__(self) -> None:
        h, w = self.map_shape
        if int(h) != h or int(w) != w or h < 1 or w < 1:
            raise GeoError(f"map_shape must be two positive integers, got {self.map_shape}")
        r, c = self.home_cell
        if int(r) != r or int(c) != c or not (0 <= r < h and 0 <= c < w):
            raise GeoError(f"home_cell {self.home_cell} is not a cell of the {h}x{w} map")
        if not (math.isfinite(self.cell_size_m) and self.cell_size_m > 0):
            raise GeoError(f"cell_size_m must be a positive number of metres, "
                           f"got {self.cell_size_m}")
        if max(h, w) * self.cell_size_m > MAX_MAP_EXTENT_M:
            raise GeoError(
                f"cell_size_m {self.cell_size_m:g} m makes the {h}x{w} map "
                f"{max(h, w) * self.cell_size_m:g} m across; at most {MAX_MAP_EXTENT_M:g} m")
        if not (math.isfinite(self.home_lat_deg) and -80.0 <= self.home_lat_deg <= 80.0):
            raise GeoError(
                f"home_lat_deg must lie in [-80, 80] degrees (flat-earth frame), "
                f"got {self.home_lat_deg}"
            )
        if not (math.isfinite(self.home_lon_deg) and -180.0 <= self.home_lon_deg <= 180.0):
            raise GeoError(f"home_lon_deg must lie in [-180, 180] degrees, got {self.home_lon_deg}")
        if not (math.isfinite(self.home_alt_amsl_m)
                and MIN_HOME_ALT_AMSL_M <= self.home_alt_amsl_m <= MAX_HOME_ALT_AMSL_M):
            raise GeoError(
                f"home_alt_amsl_m must lie in [{MIN_HOME_ALT_AMSL_M:g}, "
                f"{MAX_HOME_ALT_AMSL_M:g}] m above mean sea level, got {self.home_alt_amsl_m}")
        object.__setattr__(self, "map_shape", (int(h), int(w)))
        object.__setattr__(self, "home_cell", (int(r), int(c)))

    # -- cells <-> local NED --------------------------------------------------
    def cell_to_ned(self, cell: Cell) -> tuple[float, float]:
        """Centre of ``cell`` as ``(north_m, east_m)`` (the cell need not be on the map).

        ``north_m = -(row - home_row) * cell_size_m``, ``east_m = (col - home_col) *
        cell_size_m``.
        """
        row, col = cell
        return (
            -(row - self.home_cell[0]) * self.cell_size_m,
            (col - self.home_cell[1]) * self.cell_size_m,
        )

    def ned_to_cell(self, north_m: float, east_m: float) -> Cell:
        """The cell whose square contains ``(north_m, east_m)`` (possibly off the map).

        Squares of side ``cell_size_m`` centred on the cell centres, half-open: a point on
        a shared edge goes to the cell with the larger ``row`` / larger ``col``.
        """
        row = self.home_cell[0] + math.floor(-north_m / self.cell_size_m + 0.5)
        col = self.home_cell[1] + math.floor(east_m / self.cell_size_m + 0.5)
        return int(row), int(col)

    def contains_cell(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.map_shape[0] and 0 <= cell[1] < self.map_shape[1]

    def contains_ned(self, north_m: float, east_m: float) -> bool:
        """Geofence test (the geofence is the map edge): True when the point's cell is on the
        map (NaN or inf: False)."""
        if not (math.isfinite(north_m) and math.isfinite(east_m)):
            return False
        return self.contains_cell(self.ned_to_cell(north_m, east_m))

    # -- local NED <-> latitude / longitude ----------------------------------
    def ned_to_latlon(self, north_m: float, east_m: float) -> tuple[float, float]:
        """Equirectangular: ``(lat_deg, lon_deg)`` of a local NED point.

        ``lat = home_lat + deg(north / R)``, ``lon = home_lon + deg(east / (R cos(home_lat)))``
        on a sphere of radius :data:`EARTH_RADIUS_M` (the WGS-84 equatorial radius).
        """
        lat = self.home_lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
        lon = self.home_lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * self._cos_lat))
        return lat, lon

    def latlon_to_ned(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """Inverse of :meth:`ned_to_latlon`: ``(north_m, east_m)``."""
        north = math.radians(lat_deg - self.home_lat_deg) * EARTH_RADIUS_M
        east = math.radians(lon_deg - self.home_lon_deg) * EARTH_RADIUS_M * self._cos_lat
        return north, east

    def cell_to_latlon(self, cell: Cell) -> tuple[float, float]:
        return self.ned_to_latlon(*self.cell_to_ned(cell))

    def latlon_to_cell(self, lat_deg: float, lon_deg: float) -> Cell:
        return self.ned_to_cell(*self.latlon_to_ned(lat_deg, lon_deg))

    @property
    def _cos_lat(self) -> float:
        return math.cos(math.radians(self.home_lat_deg))
