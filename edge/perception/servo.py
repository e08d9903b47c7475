"""Visual servoing with the on-board camera (seed paper, section VI-B).

The overhead image gives the prune point in bed cm, but plants' heights make the
overhead-pixel to gantry mapping inexact. The on-board camera's image is localised inside
the overhead image by normalised cross-correlation (TM_CCOEFF_NORMED) over several scales,
one per canopy height it may be looking at, inside a window the on-board field of view
allows; the gantry then steps towards the prune point by at most 4 cm per iteration, until
within 1 cm or 6 iterations.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from edge.errors import UserError


class LocalisationFailed(Exception):
    """The on-board image could not be placed in the overhead image (reason in the message)."""


class StepRefused(Exception):
    """The gantry may not go where the servoing asked (outside the bed; why in the message)."""


@dataclass(frozen=True)
class OverheadCalibration:
    """Affine map between gantry mm (x, y) and overhead image pixels (col, row)."""

    mm_to_px: tuple[tuple[float, float, float], tuple[float, float, float]]

    @classmethod
    def fit(cls, gantry_mm: Sequence[tuple[float, float]],
            overhead_px: Sequence[tuple[float, float]]) -> OverheadCalibration:
        """Least-squares fit from at least three non-collinear pairs (marks, gantry positions)."""
        a = np.asarray(gantry_mm, float)
        b = np.asarray(overhead_px, float)
        if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 2 or len(a) < 3:
            raise ValueError("calibration needs at least three (x, y) mm / (col, row) px pairs")
        design = np.hstack([a, np.ones((len(a), 1))])
        if np.linalg.matrix_rank(design) < 3:
            raise ValueError("calibration points are collinear")
        m, *_ = np.linalg.lstsq(design, b, rcond=None)
        rows = m.T
        return cls((tuple(rows[0]), tuple(rows[1])))  # type: ignore[arg-type]

    @property
    def matrix(self) -> np.ndarray:
        return np.array(self.mm_to_px, float)

    def to_px(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        c, r = self.matrix @ np.array([x_mm, y_mm, 1.0])
        return float(c), float(r)

    def to_mm(self, col: float, row: float) -> tuple[float, float]:
        m = self.matrix
        x, y = np.linalg.solve(m[:, :2], np.array([col, row]) - m[:, 2])
        return float(x), float(y)

    def residual_px(self, gantry_mm: Sequence[tuple[float, float]],
                    overhead_px: Sequence[tuple[float, float]]) -> float:
        """Root-mean-square error of the fit on the given pairs, px."""
        err = [math.dist(self.to_px(*a), b) for a, b in zip(gantry_mm, overhead_px, strict=True)]
        return float(np.sqrt(np.mean(np.square(err))))

    def save(self, path: Path) -> None:
        path.write_text(json.dumps({"mm_to_px": self.mm_to_px}, indent=2) + "\n")

    @classmethod
    def load(cls, path: Path) -> OverheadCalibration:
        try:
            doc = json.loads(path.read_text())
            m = tuple(tuple(float(v) for v in row) for row in doc["mm_to_px"])
            assert len(m) == 2 and all(len(r) == 3 for r in m)
        except (OSError, ValueError, KeyError, AssertionError, TypeError) as exc:
            raise UserError(f"camera calibration {path} is unreadable: {exc}") from None
        return cls(m)  # type: ignore[arg-type]


@dataclass(frozen=True)
class OnboardCameraModel:
    """A downward pinhole camera on the gantry: scale changes with the depth below it."""

    focal_px: float
    resolution: tuple[int, int]
    height_cm: float
    rotation_deg: float = 0.0

    @classmethod
    def from_fov(cls, fov_deg: float, resolution: tuple[int, int], height_cm: float,
                 rotation_deg: float = 0.0) -> OnboardCameraModel:
        return cls(0.5 * resolution[0] / math.tan(math.radians(fov_deg) / 2), resolution,
                   height_cm, rotation_deg)

    def cm_per_px_at(self, z_cm: float) -> float:
        """Image scale on the plane z_cm above the soil (cm per px)."""
        return max(self.height_cm - z_cm, 1.0) / self.focal_px


@dataclass(frozen=True)
class Localisation:
    """Where the on-board image lies: the bed point under its centre (cm), the canopy height
    whose scale matched best (cm), and the NCC score."""

    center_cm: tuple[float, float]
    canopy_height_cm: float
    score: float


@dataclass(frozen=True)
class LocaliserConfig:
    """Search parameters; the window is around the expected camera position (cm)."""

    window_cm: tuple[float, float] = (22.0, 10.0)
    heights_cm: tuple[float, ...] = tuple(float(h) for h in np.linspace(0.0, 42.0, 15))
    min_score: float = 0.4
    coarse_factor: float = 0.25
    fine_factor: float = 0.5
    # the central half of the image: no black corners after rotation, and less parallax
    # between canopy and soil, which scale differently with height
    keep_fraction: float = 0.5
    # what is matched: "gray" (brightness), "chroma" (the red and green shares of
    # brightness, blind to shadows and exposure), "highpass" (log brightness less its ~3 cm
    # local mean, blind to slow light changes), or "chroma+highpass" (the default: on the
    # held-out gardens under the on-board camera's own light it places no image more than
    # 2 cm off, where brightness alone misplaces some; tools/bench_servo.py --feature)
    feature: str = "chroma+highpass"
    # the refinement matches only the central part of the image (None: all that is kept),
    # where canopy and soil move least against each other with the scale
    fine_keep_fraction: float | None = 0.2


class Localiser:
    """Places on-board images in one overhead image (its scale in px/cm along x and y)."""

    def __init__(self, overhead_bgr: np.ndarray, px_per_cm: tuple[float, float],
                 camera: OnboardCameraModel, config: LocaliserConfig | None = None) -> None:
        self.config = config or LocaliserConfig()
        self.camera = camera
        self.px_per_cm = px_per_cm
        gray = self._features(overhead_bgr, 3.0 * px_per_cm[0])
        self._levels = {f: cv2.resize(gray, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
                        for f in {self.config.coarse_factor, self.config.fine_factor}}

    def _features(self, bgr: np.ndarray, px_per_3cm: float) -> np.ndarray:
        """The matched image of a BGR image (`px_per_3cm`: its scale, for the high-pass)."""
        kind = self.config.feature
        if kind == "gray":
            return cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        f = bgr.astype(np.float32)
        out = []
        if "chroma" in kind:
            total = f.sum(axis=2) + 30.0
            out += [f[:, :, 2] / total * 255.0, f[:, :, 1] / total * 255.0]
        if "highpass" in kind:
            log = np.log1p(f.mean(axis=2))
            local = cv2.GaussianBlur(log, (0, 0), max(1.0, px_per_3cm))
            out.append((log - local) * 64.0)
        return out[0] if len(out) == 1 else cv2.merge(out)

    def _aligned(self, onboard_bgr: np.ndarray) -> np.ndarray:
        """The on-board image's features, turned to the bed's axes."""
        gray = self._features(onboard_bgr, 3.0 / self.camera.cm_per_px_at(0.0))
        h, w = gray.shape[:2]
        if self.camera.rotation_deg:
            m = cv2.getRotationMatrix2D((w / 2 - 0.5, h / 2 - 0.5), -self.camera.rotation_deg, 1)
            gray = cv2.warpAffine(gray, m, (w, h), flags=cv2.INTER_LINEAR)
        return gray

    @staticmethod
    def _centre(aligned: np.ndarray, keep_fraction: float) -> np.ndarray:
        """The central `keep_fraction` of the aligned features (a view)."""
        h, w = aligned.shape[:2]
        kh, kw = round(h * keep_fraction / 2), round(w * keep_fraction / 2)
        return aligned[h // 2 - kh: h // 2 + kh, w // 2 - kw: w // 2 + kw]

    def _search(self, template: np.ndarray, expected_cm: tuple[float, float], z_cm: float,
                factor: float, window_cm: tuple[float, float]) -> tuple[float, tuple[float, float]]:
        """Best NCC and the matched centre (cm) for plane z at one pyramid level."""
        image = self._levels[factor]
        k = self.camera.cm_per_px_at(z_cm)
        sx, sy = self.px_per_cm[0] * k * factor, self.px_per_cm[1] * k * factor
        th, tw = template.shape[:2]
        t = cv2.resize(template, (max(4, round(tw * sx)), max(4, round(th * sy))),
                       interpolation=cv2.INTER_AREA)
        t_h, t_w = t.shape[:2]
        cx = expected_cm[0] * self.px_per_cm[0] * factor
        cy = expected_cm[1] * self.px_per_cm[1] * factor
        wx = window_cm[0] * self.px_per_cm[0] * factor
        wy = window_cm[1] * self.px_per_cm[1] * factor
        x0, x1 = round(cx - wx - t_w / 2), round(cx + wx + t_w / 2)
        y0, y1 = round(cy - wy - t_h / 2), round(cy + wy + t_h / 2)
        x0, y0 = max(0, x0), max(0, y0)
        x1, y1 = min(image.shape[1], x1), min(image.shape[0], y1)
        region = image[y0:y1, x0:x1]
        if region.shape[0] < t_h or region.shape[1] < t_w:
            return -1.0, expected_cm
        res = cv2.matchTemplate(region, t, cv2.TM_CCOEFF_NORMED)
        _, score, _, (bx, by) = cv2.minMaxLoc(res)
        col = x0 + bx + t_w / 2
        row = y0 + by + t_h / 2
        return float(score), (col / (self.px_per_cm[0] * factor),
                              row / (self.px_per_cm[1] * factor))

    def localise(self, onboard_bgr: np.ndarray, expected_cm: tuple[float, float]) -> Localisation:
        """Place the image; raise LocalisationFailed when no scale scores `min_score`."""
        if onboard_bgr is None or onboard_bgr.ndim != 3 or onboard_bgr.size == 0:
            raise LocalisationFailed("the on-board image is empty or not a colour image")
        cfg = self.config
        aligned = self._aligned(onboard_bgr)  # once: the fine search crops the same features
        template = self._centre(aligned, cfg.keep_fraction)
        spread = template.reshape(-1, 1 if template.ndim == 2 else template.shape[2]).std(0)
        if float(spread.max()) < (2.0 if cfg.feature == "gray" else 0.5):
            raise LocalisationFailed("the on-board image is featureless (covered or dark)")
        coarse = [(*self._search(template, expected_cm, z, cfg.coarse_factor, cfg.window_cm), z)
                  for z in cfg.heights_cm]
        score, centre, z_best = max(coarse, key=lambda t: t[0])
        i = cfg.heights_cm.index(z_best)
        near = cfg.heights_cm[max(0, i - 1): i + 2]
        step_cm = 2.0 / (self.px_per_cm[0] * cfg.coarse_factor)
        fine_template = (template if cfg.fine_keep_fraction is None
                         else self._centre(aligned, cfg.fine_keep_fraction))
        fine = [(*self._search(fine_template, centre, z, cfg.fine_factor, (step_cm, step_cm)),
                 z) for z in near]
        f_score, f_centre, f_z = max(fine, key=lambda t: t[0])
        if f_score >= score:
            score, centre, z_best = f_score, f_centre, f_z
        if score < cfg.min_score:
            raise LocalisationFailed(f"best match score {score:.2f} is below {cfg.min_score:.2f}")
        return Localisation(centre, z_best, score)


@dataclass(frozen=True)
class ServoConfig:
    """Step limit, the required accuracy, and the tighter aim that leaves a margin for the
    localisation's own error (a stop at a measured 0.9 cm can truly be 1.2 cm off)."""

    max_step_cm: float = 4.0
    tolerance_cm: float = 1.0
    aim_cm: float = 0.5
    max_iterations: int = 6


@dataclass(frozen=True)
class ServoStep:
    commanded_cm: tuple[float, float]
    observed_cm: tuple[float, float] | None
    error_cm: float | None
    score: float | None


@dataclass
class ServoResult:
    """Outcome of one servoing run: the last command, its error to the target, and why."""

    converged: bool
    iterations: int
    commanded_cm: tuple[float, float]
    error_cm: float | None
    reason: str
    steps: list[ServoStep] = field(default_factory=list)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


async def servo_to(
    target_cm: tuple[float, float],
    start_cm: tuple[float, float],
    move: Callable[[tuple[float, float]], Awaitable[None]],
    capture: Callable[[], Awaitable[np.ndarray]],
    locate: Callable[[np.ndarray, tuple[float, float]], Localisation],
    config: ServoConfig | None = None,
) -> ServoResult:
    """Bring the camera over `target_cm`: localise, step at most `max_step_cm`, repeat until
    within `aim_cm` (or `tolerance_cm` at the last of `max_iterations`).

    `move` sends the gantry to a commanded bed position (cm), raising StepRefused where it
    may not go (the run then fails with the reason, the gantry where it was); `capture`
    takes an on-board image, `locate` places it (run in a worker thread, off the event
    loop).
    """
    cfg = config or ServoConfig()
    cmd = start_cm
    steps: list[ServoStep] = []
    try:
        await move(cmd)
    except StepRefused as exc:
        return ServoResult(False, 0, cmd, None, f"step refused: {exc}", steps)
    for i in range(1, cfg.max_iterations + 1):
        image = await capture()
        try:
            loc = await asyncio.to_thread(locate, image, cmd)
        except LocalisationFailed as exc:
            steps.append(ServoStep(cmd, None, None, None))
            return ServoResult(False, i, cmd, None, f"localisation failed: {exc}", steps)
        ex, ey = target_cm[0] - loc.center_cm[0], target_cm[1] - loc.center_cm[1]
        err = math.hypot(ex, ey)
        steps.append(ServoStep(cmd, loc.center_cm, err, loc.score))
        if err <= min(cfg.aim_cm, cfg.tolerance_cm) or (
                i == cfg.max_iterations and err <= cfg.tolerance_cm):
            return ServoResult(True, i, cmd, err, f"within {cfg.tolerance_cm:g} cm", steps)
        if i == cfg.max_iterations:
            break
        scale = min(1.0, cfg.max_step_cm / err)
        cmd = (cmd[0] + ex * scale, cmd[1] + ey * scale)
        try:
            await move(cmd)
        except StepRefused as exc:
            return ServoResult(False, i, cmd, err, f"step refused: {exc}", steps)
    return ServoResult(False, cfg.max_iterations, cmd, steps[-1].error_cm,
                       f"not within {cfg.tolerance_cm:g} cm after {cfg.max_iterations} iterations",
                       steps)


@dataclass(frozen=True)
class CutCheck:
    """Whether the leaf's region changed after the cut: its NCC before / after, and the verdict."""

    leaf_gone: bool
    ncc: float


def check_cut(before_bgr: np.ndarray, after_bgr: np.ndarray, threshold: float = 0.65) -> CutCheck:
    """Compare the leaf's region before and after a cut (same size crops): low NCC = gone."""
    if before_bgr.shape != after_bgr.shape or before_bgr.size == 0:
        raise ValueError(f"before / after crops differ: {before_bgr.shape} vs {after_bgr.shape}")
    a = cv2.cvtColor(before_bgr, cv2.COLOR_BGR2GRAY)
    b = cv2.cvtColor(after_bgr, cv2.COLOR_BGR2GRAY)
    ncc = float(cv2.matchTemplate(a, b, cv2.TM_CCOEFF_NORMED)[0, 0])
    if not math.isfinite(ncc):  # a flat crop: compare means instead
        ncc = 1.0 if abs(float(a.mean()) - float(b.mean())) < 5 else 0.0
    return CutCheck(ncc < threshold, ncc)
