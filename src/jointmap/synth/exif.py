"""EXIF GPS tags for JPEGs (Pillow), from world (projected CRS) camera centres via pyproj.

:func:`gps_exif` builds a Pillow :class:`PIL.Image.Exif` with GPSLatitude/Longitude (degrees,
minutes, seconds as rationals), refs, GPSAltitude (the world z, metres, as given: the cloud's
elevation), GPSMapDatum WGS-84, plus Make / Model / FocalLength(In35mmFilm) and the date.
:func:`read_gps` reads them back (lat, lon, alt), and :func:`to_lonlat` /
:func:`from_lonlat` convert between the site CRS and WGS84.
"""

from __future__ import annotations

from fractions import Fraction

from PIL import ExifTags, Image
from PIL.TiffImagePlugin import IFDRational

GPS_IFD = ExifTags.IFD.GPSInfo
EXIF_IFD = ExifTags.IFD.Exif


def _transformer(crs: str, inverse: bool = False):
    from pyproj import Transformer

    if inverse:
        return Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    return Transformer.from_crs(crs, "EPSG:4326", always_xy=True)


def to_lonlat(x, y, crs: str):
    """Projected (x, y) in ``crs`` (e.g. ``"EPSG:32650"``) -> (lon, lat) degrees."""
    return _transformer(crs).transform(x, y)


def from_lonlat(lon, lat, crs: str):
    return _transformer(crs, inverse=True).transform(lon, lat)


def _dms(deg: float):
    deg = abs(float(deg))
    d = int(deg)
    m = int((deg - d) * 60)
    s = (deg - d - m / 60.0) * 3600.0
    return (IFDRational(d, 1), IFDRational(m, 1), IFDRational(int(round(s * 1e6)), 1000000))


def gps_exif(
    lat: float,
    lon: float,
    alt: float,
    *,
    focal_mm: float | None = None,
    focal_35mm: int | None = None,
    datetime: str = "2024:06:01 11:00:00",
    make: str = "jointmap",
    model: str = "synthetic UAV camera",
) -> Image.Exif:
    exif = Image.Exif()
    exif[ExifTags.Base.Make] = make
    exif[ExifTags.Base.Model] = model
    exif[ExifTags.Base.DateTime] = datetime
    ex = exif.get_ifd(EXIF_IFD)
    ex[ExifTags.Base.DateTimeOriginal] = datetime
    if focal_mm is not None:
        fr = Fraction(float(focal_mm)).limit_denominator(1000)
        ex[ExifTags.Base.FocalLength] = IFDRational(fr.numerator, fr.denominator)
    if focal_35mm is not None:
        ex[ExifTags.Base.FocalLengthIn35mmFilm] = int(focal_35mm)
    g = exif.get_ifd(GPS_IFD)
    g[ExifTags.GPS.GPSVersionID] = b"\x02\x03\x00\x00"
    g[ExifTags.GPS.GPSLatitudeRef] = "N" if lat >= 0 else "S"
    g[ExifTags.GPS.GPSLatitude] = _dms(lat)
    g[ExifTags.GPS.GPSLongitudeRef] = "E" if lon >= 0 else "W"
    g[ExifTags.GPS.GPSLongitude] = _dms(lon)
    g[ExifTags.GPS.GPSAltitudeRef] = 0 if alt >= 0 else 1
    a = Fraction(abs(float(alt))).limit_denominator(1000)
    g[ExifTags.GPS.GPSAltitude] = IFDRational(a.numerator, a.denominator)
    g[ExifTags.GPS.GPSMapDatum] = "WGS-84"
    return exif


def read_gps(path) -> tuple[float, float, float] | None:
    """(lat, lon, alt) from a JPEG's EXIF GPS tags, or None."""
    with Image.open(path) as im:
        g = im.getexif().get_ifd(GPS_IFD)
    if not g or ExifTags.GPS.GPSLatitude not in g:
        return None

    def deg(v):
        d, m, s = (float(x) for x in v)
        return d + m / 60.0 + s / 3600.0

    lat = deg(g[ExifTags.GPS.GPSLatitude]) * (
        -1 if g.get(ExifTags.GPS.GPSLatitudeRef) == "S" else 1
    )
    lon = deg(g[ExifTags.GPS.GPSLongitude]) * (
        -1 if g.get(ExifTags.GPS.GPSLongitudeRef) == "W" else 1
    )
    alt = float(g.get(ExifTags.GPS.GPSAltitude, 0.0))
    if g.get(ExifTags.GPS.GPSAltitudeRef) in (1, b"\x01"):
        alt = -alt
    return lat, lon, alt
