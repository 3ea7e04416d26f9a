"""The TOMD rig: LiDAR→camera calibration, its file formats and its checks.

Conventions (stated once, used everywhere):

- ``p_cam = R @ p_lidar + t``, metres. LiDAR axes x forward / y left / z up,
  camera axes x right / y down / z forward.
- ``K`` is the 3×3 pinhole matrix of the *left* rectified camera, for an image
  of ``image_size = (width, height)`` pixels.
- Pixel origin. The published K places the centre of the top-left pixel at
  (1, 1) (one-based, as MATLAB's calibrator does), which is why the paper's
  projection subtracts (1, 1) after rounding. :data:`PIXEL_ORIGIN` records this;
  the synthetic world renders with the same convention so that projection lands
  on the right pixels, and :func:`scale_intrinsics` keeps it when resizing.

Files read by :func:`parse_calibration` (format detected from the text):

- the release's ``calibration.txt``: labelled matrices (``R:`` / ``t:`` / ``K:``
  / ``D:``, values on the same or following lines, commas or brackets optional);
- the same keys in a JSON-like form (``{"R": [[...]], "t": [...], ...}``);
- ORFD calib files (``cam_K``, ``lidar_R``, ``lidar_T``; ``cam_RT`` ignored);
- YAML/JSON written by :meth:`Calibration.to_dict` (keys ``R``, ``t``, ``K``,
  ``distortion``, ``image_size``).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import yaml

from tomd_datasets.errors import CalibrationError

__all__ = [
    "DEFAULT_IMAGE_SIZE",
    "PIXEL_ORIGIN",
    "Calibration",
    "default_calibration",
    "load_calibration",
    "parse_calibration",
    "scale_intrinsics",
]

#: Image size (width, height) of the ZED X left camera in the paper's table.
DEFAULT_IMAGE_SIZE: tuple[int, int] = (1920, 1080)

#: Coordinate of the top-left pixel's centre under the published K (one-based).
PIXEL_ORIGIN: float = 1.0

_DEFAULT_R = (
    (-0.00913489, -0.999751, 0.0203534),
    (0.0402352, -0.0207053, -0.998976),
    (0.999148, -0.00830661, 0.0404143),
)
_DEFAULT_T = (-0.0902282, 0.12678, 0.0139012)
_DEFAULT_K = ((826.947, 0.0, 1012.73), (0.0, 737.323, 573.967), (0.0, 0.0, 1.0))

#: Tolerance on ``|RᵀR − I|`` (max abs). The published R is orthonormal to ~2e-5.
ORTHONORMAL_TOL: float = 1e-3

Float64Array = npt.NDArray[np.float64]


def _arr(values: object, shape: tuple[int, ...], name: str) -> Float64Array:
    try:
        out = np.asarray(values, dtype=np.float64).reshape(shape)
    except (TypeError, ValueError) as err:
        raise CalibrationError(f"{name} must have {int(np.prod(shape))} numbers") from err
    return out


@dataclass(frozen=True)
class Calibration:
    """LiDAR→left-camera extrinsics and left-camera intrinsics.

    Attributes:
        R: 3×3 rotation, LiDAR frame → camera frame.
        t: translation (3,), metres, in the camera frame.
        K: 3×3 pinhole intrinsics for ``image_size`` (one-based pixel origin).
        distortion: distortion coefficients (k1, k2, p1, p2, k3); the release's
            images are rectified, so these are zero.
        image_size: (width, height) in pixels that ``K`` refers to.
        baseline: stereo baseline in metres (left→right along camera x); used
            only by the synthetic world to place the right camera.
    """

    R: Float64Array
    t: Float64Array
    K: Float64Array
    distortion: Float64Array = field(default_factory=lambda: np.zeros(5))
    image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE
    baseline: float = 0.12

    def __post_init__(self) -> None:
        object.__setattr__(self, "R", _arr(self.R, (3, 3), "R"))
        object.__setattr__(self, "t", _arr(self.t, (3,), "t"))
        object.__setattr__(self, "K", _arr(self.K, (3, 3), "K"))
        object.__setattr__(self, "distortion", np.asarray(self.distortion, np.float64).ravel())
        w, h = (int(v) for v in self.image_size)
        object.__setattr__(self, "image_size", (w, h))
        self.validate()

    # -- checks ---------------------------------------------------------------
    def validate(self) -> None:
        """Raise :class:`CalibrationError` unless the calibration is physical.

        Checks: all values finite; R orthonormal with det +1 (within
        :data:`ORTHONORMAL_TOL`); K upper-triangular with positive focal lengths
        and K[2, 2] = 1; the principal point inside the image.
        """
        for name in ("R", "t", "K"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise CalibrationError(f"{name} contains NaN or infinity")
        err = float(np.max(np.abs(self.R.T @ self.R - np.eye(3))))
        if err > ORTHONORMAL_TOL:
            raise CalibrationError(f"R is not orthonormal (max |RᵀR − I| = {err:.3g})")
        det = float(np.linalg.det(self.R))
        if det < 0:
            raise CalibrationError(f"R is a reflection (det = {det:.4f}), not a rotation")
        K = self.K
        if abs(K[1, 0]) + abs(K[2, 0]) + abs(K[2, 1]) > 1e-9:
            raise CalibrationError("K is not upper-triangular")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise CalibrationError(f"K has non-positive focal lengths ({K[0, 0]}, {K[1, 1]})")
        if abs(K[2, 2] - 1.0) > 1e-9:
            raise CalibrationError(f"K[2, 2] must be 1, got {K[2, 2]}")
        w, h = self.image_size
        if w <= 0 or h <= 0:
            raise CalibrationError(f"image size must be positive, got {w}x{h}")
        cx, cy = K[0, 2], K[1, 2]
        if not (0 < cx < w + PIXEL_ORIGIN and 0 < cy < h + PIXEL_ORIGIN):
            raise CalibrationError(
                f"principal point ({cx:.1f}, {cy:.1f}) lies outside a {w}x{h} image: "
                "K does not belong to this image size"
            )

    def check_image_size(self, width: int, height: int, *, source: str = "image") -> None:
        """Raise :class:`CalibrationError` if an image is not the size K refers to."""
        if (width, height) != self.image_size:
            raise CalibrationError(
                f"{source} is {width}x{height} but the calibration's K is for "
                f"{self.image_size[0]}x{self.image_size[1]}; pass a matching calibration "
                "or rescale it with Calibration.scaled()"
            )

    # -- derived --------------------------------------------------------------
    def scaled(self, width: int, height: int) -> Calibration:
        """The same rig with K rescaled to an image of ``width × height`` pixels."""
        K = scale_intrinsics(self.K, self.image_size, (width, height))
        return Calibration(
            R=self.R,
            t=self.t,
            K=K,
            distortion=self.distortion,
            image_size=(width, height),
            baseline=self.baseline,
        )

    def to_dict(self) -> dict[str, object]:
        """A JSON/YAML-ready dict that :func:`parse_calibration` reads back."""
        return {
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "K": self.K.tolist(),
            "distortion": self.distortion.tolist(),
            "image_size": list(self.image_size),
            "baseline": self.baseline,
        }

    def to_text(self) -> str:
        """The release's ``calibration.txt`` form: labelled plain-text matrices."""

        def rows(a: Float64Array) -> str:
            a2 = np.atleast_2d(a)
            return "\n".join(" ".join(f"{v:.9g}" for v in row) for row in a2)

        return (
            "# LiDAR -> left camera calibration: p_cam = R * p_lidar + t (metres)\n"
            f"R:\n{rows(self.R)}\n"
            f"t:\n{rows(self.t)}\n"
            f"K:\n{rows(self.K)}\n"
            f"distortion:\n{rows(self.distortion)}\n"
            f"image_size:\n{self.image_size[0]} {self.image_size[1]}\n"
            f"baseline:\n{self.baseline:.9g}\n"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Calibration):
            return NotImplemented
        return (
            self.image_size == other.image_size
            and np.allclose(self.R, other.R, rtol=0, atol=1e-9)
            and np.allclose(self.t, other.t, rtol=0, atol=1e-9)
            and np.allclose(self.K, other.K, rtol=0, atol=1e-6)
            and np.allclose(self.distortion, other.distortion, rtol=0, atol=1e-9)
        )

    __hash__ = None  # type: ignore[assignment]


def default_calibration() -> Calibration:
    """The TOMD rig's published calibration, for 1920×1080 images."""
    return Calibration(R=np.array(_DEFAULT_R), t=np.array(_DEFAULT_T), K=np.array(_DEFAULT_K))


def scale_intrinsics(
    K: npt.ArrayLike,
    from_size: tuple[int, int],
    to_size: tuple[int, int],
    *,
    pixel_origin: float = PIXEL_ORIGIN,
) -> Float64Array:
    """Rescale intrinsics from an image of ``from_size`` to ``to_size`` (width, height).

    Pixel *edges* scale, not pixel centres: a point at continuous coordinate x
    (with the top-left pixel's centre at ``pixel_origin``) maps to
    ``(x − o + 0.5)·s − 0.5 + o``. Focal lengths scale by s; skew by sx.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise CalibrationError(f"K must be 3x3, got shape {K.shape}")
    (w0, h0), (w1, h1) = from_size, to_size
    if min(w0, h0, w1, h1) <= 0:
        raise CalibrationError(f"image sizes must be positive: {from_size} -> {to_size}")
    sx, sy = w1 / w0, h1 / h0
    o = pixel_origin
    out = K.copy()
    out[0, 0] *= sx
    out[0, 1] *= sx
    out[1, 1] *= sy
    out[0, 2] = (K[0, 2] - o + 0.5) * sx - 0.5 + o
    out[1, 2] = (K[1, 2] - o + 0.5) * sy - 0.5 + o
    return out


# -- parsing ---------------------------------------------------------------------

_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_LABEL = re.compile(r"[\"']?([A-Za-z_][A-Za-z0-9_]*)[\"']?\s*[:=]")

_ALIASES: dict[str, str] = {
    "r": "R",
    "rotation": "R",
    "lidar_r": "R",
    "r_lidar_to_cam": "R",
    "t": "t",
    "translation": "t",
    "lidar_t": "t",
    "t_lidar_to_cam": "t",
    "k": "K",
    "cam_k": "K",
    "camera_matrix": "K",
    "intrinsics": "K",
    "d": "distortion",
    "dist": "distortion",
    "distortion": "distortion",
    "distortion_coefficients": "distortion",
    "image_size": "image_size",
    "size": "image_size",
    "baseline": "baseline",
}

_EXPECTED = {"R": 9, "t": 3, "K": 9, "image_size": 2, "baseline": 1}
_MAX_TEXT = 1 << 20  # a calibration file is a few hundred bytes; refuse megabytes


def _segments(text: str) -> dict[str, list[float]]:
    """Split labelled text into ``{canonical key: numbers}``; unknown labels are skipped."""
    lines = [ln.split("#", 1)[0] for ln in text.splitlines()]
    body = "\n".join(lines)
    labels = list(_LABEL.finditer(body))
    out: dict[str, list[float]] = {}
    for i, m in enumerate(labels):
        end = labels[i + 1].start() if i + 1 < len(labels) else len(body)
        key = _ALIASES.get(m.group(1).lower())
        if key is None:
            continue
        nums = [float(x) for x in _NUMBER.findall(body[m.end() : end])]
        if key in out:
            raise CalibrationError(f"key {m.group(1)!r} appears twice")
        out[key] = nums
    return out


def parse_calibration(text: str, *, source: str = "calibration") -> Calibration:
    """Parse any supported calibration text (see the module docstring).

    Raises:
        CalibrationError: naming ``source`` and the cause, when a required key
            (R, t, K) is missing, has the wrong count of numbers, or the result
            fails :meth:`Calibration.validate`.
    """
    if len(text) > _MAX_TEXT:
        raise CalibrationError(f"{source}: {len(text)} bytes is too large for a calibration")
    segs: dict[str, list[float]]
    stripped = text.strip()
    try:
        if stripped.startswith("{"):
            try:
                data = json.loads(stripped)
            except ValueError:  # not JSON (or an integer over Python's digit limit)
                segs = _segments(stripped)
            except RecursionError as err:
                raise CalibrationError("JSON is nested too deeply") from err
            else:
                segs = _flatten_mapping(data)
        else:
            segs = _segments(stripped)
    except CalibrationError as err:
        raise CalibrationError(f"{source}: {err}") from err
    missing = [k for k in ("R", "t", "K") if k not in segs]
    if missing:
        raise CalibrationError(
            f"{source}: no {', '.join(missing)} found (expected labelled R, t, K matrices)"
        )
    for key, n in _EXPECTED.items():
        if key in segs and len(segs[key]) != n:
            raise CalibrationError(f"{source}: {key} has {len(segs[key])} numbers, expected {n}")
    kwargs: dict[str, object] = {"R": segs["R"], "t": segs["t"], "K": segs["K"]}
    if "distortion" in segs:
        kwargs["distortion"] = segs["distortion"]
    if "image_size" in segs:
        w, h = segs["image_size"]
        if not all(math.isfinite(v) and v == int(v) and 0 < v < 1 << 20 for v in (w, h)):
            raise CalibrationError(f"{source}: image_size {w:g}x{h:g} is not two pixel counts")
        kwargs["image_size"] = (int(w), int(h))
    if "baseline" in segs:
        kwargs["baseline"] = float(segs["baseline"][0])
    try:
        return Calibration(**kwargs)  # type: ignore[arg-type]
    except CalibrationError as err:
        raise CalibrationError(f"{source}: {err}") from err


def _flatten_mapping(data: object) -> dict[str, list[float]]:
    if not isinstance(data, dict):
        raise CalibrationError("expected a mapping of R, t, K")
    out: dict[str, list[float]] = {}
    for k, v in data.items():
        key = _ALIASES.get(str(k).lower())
        if key is None:
            continue
        try:
            out[key] = [float(x) for x in np.asarray(v, dtype=np.float64).ravel()]
        except (TypeError, ValueError, OverflowError, RecursionError) as err:
            raise CalibrationError(f"{k} is not numeric") from err
    return out


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration file (``calibration.txt``, ORFD calib, YAML or JSON).

    Raises:
        CalibrationError: the file is missing, unreadable, or invalid.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()[: _MAX_TEXT + 1]
    except OSError as err:
        raise CalibrationError(f"{p}: cannot read calibration ({err.strerror})") from err
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise CalibrationError(f"{p}: calibration is not UTF-8 text") from err
    if p.suffix.lower() in {".yaml", ".yml"}:
        try:
            # aliases let a few bytes of YAML expand exponentially when re-serialised
            # ("billion laughs"); a calibration never needs them
            if any(isinstance(ev, yaml.AliasEvent) for ev in yaml.parse(text, yaml.SafeLoader)):
                raise CalibrationError(f"{p}: YAML aliases (*name) are not accepted")
            data = yaml.safe_load(text)
            blob = json.dumps(data, default=list)
        except yaml.YAMLError as err:
            raise CalibrationError(f"{p}: invalid YAML ({err})") from err
        except (TypeError, ValueError, RecursionError) as err:  # dates, sets, deep nesting
            raise CalibrationError(f"{p}: YAML holds values that are not numbers ({err})") from err
        return parse_calibration(blob, source=str(p))
    return parse_calibration(text, source=str(p))
