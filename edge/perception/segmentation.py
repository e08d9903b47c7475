"""Plant-type segmentation of overhead images with an exported ONNX model and its card.

The camera image is reduced to the model's scale, cut into overlapping tiles, and the
tiles' class likelihoods are blended with a tapered window. The image is processed in bands
of tile rows, so only one band of likelihoods is held at a time (peak memory is bounded by
the band, not the image). The optional location prior multiplies the likelihoods before
the arg-max.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from edge.garden.types import plant_catalog
from edge.perception.model_card import (
    MODELS_DIR,
    ModelError,
    SegmentationCard,
    check_io,
    load_card,
    open_session,
)
from edge.perception.prior import LocationPrior

DEFAULT_MODEL = MODELS_DIR / "segmentation.onnx"


@dataclass(frozen=True)
class Segmentation:
    """Label ids (0 soil, catalog label id per type) at the model's scale (px/cm x, y)."""

    labels: np.ndarray
    px_per_cm: tuple[float, float]

    def labels_at(self, shape_hw: tuple[int, int]) -> np.ndarray:
        """The labels resized (nearest) to an image of `shape_hw` pixels."""
        h, w = shape_hw
        return cv2.resize(self.labels, (w, h), interpolation=cv2.INTER_NEAREST)


SOFTMAX, LOGITS = "NCHW float32 softmax", "NCHW float32 logits"
OUTPUT_LAYOUTS = (SOFTMAX, LOGITS)
"""What a segmentation model may give: likelihoods, or logits that `softmax_classes` turns
into likelihoods (onnxruntime's softmax over the class axis of NCHW took about 40 % of a
tile's inference time; numpy's is a few times faster)."""


def softmax_classes(logits: np.ndarray) -> np.ndarray:
    """Softmax over axis 1 of float32 (N, C, H, W) logits, in place; returns them."""
    logits -= logits.max(axis=1, keepdims=True)
    np.exp(logits, out=logits)
    logits /= logits.sum(axis=1, keepdims=True)
    return logits


class SegmentationModel:
    """An ONNX segmentation model with its card; load with `SegmentationModel.load`."""

    def __init__(self, session, card: SegmentationCard, path: Path, *,
                 flip_tta: bool = False) -> None:
        self.session = session
        self.card = card
        self.path = path
        self.flip_tta = flip_tta
        self._window = self._taper(card.tile_px, card.tile_overlap_px)

    @classmethod
    def load(cls, path: str | Path = DEFAULT_MODEL, card_path: str | Path | None = None,
             *, threads: int | None = None, flip_tta: bool = False) -> SegmentationModel:
        """Load and check a model; warm its session with one tile. `flip_tta`: average each
        tile's likelihoods with those of its mirror image (twice the inference time)."""
        path = Path(path)
        card = load_card(Path(card_path) if card_path else path.with_suffix(".json"),
                         SegmentationCard)
        expected = ["background", *plant_catalog().names]
        if card.classes != expected:
            raise ModelError(f"model card of {path} lists classes {card.classes},"
                             f" this build expects {expected}")
        if card.tile_overlap_px * 2 >= card.tile_px:
            raise ModelError(f"model card of {path}: tile overlap {card.tile_overlap_px} px is"
                             f" too large for {card.tile_px} px tiles")
        if card.onnx.output_layout not in OUTPUT_LAYOUTS:
            raise ModelError(f"model card of {path}: output layout"
                             f" {card.onnx.output_layout!r} is not one of"
                             f" {', '.join(map(repr, OUTPUT_LAYOUTS))}")
        if card.tile_px % card.onnx.side_multiple_px:
            raise ModelError(f"model card of {path}: {card.tile_px} px tiles, but the graph"
                             f" takes sides that are multiples of {card.onnx.side_multiple_px}"
                             " px only")
        session = open_session(path, threads)
        check_io(session, path, card.onnx.input, card.onnx.output, 3)
        model = cls(session, card, path, flip_tta=flip_tta)
        try:
            out = model._run(np.zeros((1, 3, card.tile_px, card.tile_px), np.float32))
        except Exception as exc:  # onnxruntime's errors have no common base class
            raise ModelError(f"model {path} cannot run a {card.tile_px} px tile:"
                             f" {str(exc).splitlines()[0]}") from None
        if out.shape != (1, len(expected), card.tile_px, card.tile_px):
            raise ModelError(f"model {path} gives output shape {out.shape},"
                             f" expected (1, {len(expected)}, {card.tile_px}, {card.tile_px})")
        return model

    @property
    def n_classes(self) -> int:
        return len(self.card.classes)

    def _infer(self, batch: np.ndarray) -> np.ndarray:
        """Class likelihoods (N, C, H, W) of a batch of normalised tiles."""
        out = self.session.run([self.card.onnx.output], {self.card.onnx.input: batch})[0]
        if self.card.onnx.output_layout == LOGITS:
            out = softmax_classes(out)
        return out

    def _run(self, batch: np.ndarray) -> np.ndarray:
        out = self._infer(batch)
        if self.flip_tta:
            mirrored = self._infer(np.ascontiguousarray(batch[..., ::-1]))
            out = 0.5 * (out + mirrored[..., ::-1])
        return out

    @staticmethod
    def _taper(tile: int, overlap: int) -> np.ndarray:
        ramp = np.ones(tile, np.float32)
        if overlap:
            edge = (np.arange(overlap, dtype=np.float32) + 0.5) / overlap
            ramp[:overlap], ramp[-overlap:] = edge, edge[::-1]
        return np.outer(ramp, ramp)

    def to_model_scale(self, image_bgr: np.ndarray,
                       px_per_cm: tuple[float, float]) -> tuple[np.ndarray, tuple[float, float]]:
        """The image resized to the model's px/cm (area averaging when reducing)."""
        s = self.card.px_per_cm
        h, w = image_bgr.shape[:2]
        size = (max(1, round(w * s / px_per_cm[0])), max(1, round(h * s / px_per_cm[1])))
        shrink = size[0] < w
        img = cv2.resize(image_bgr, size, interpolation=cv2.INTER_AREA if shrink
                         else cv2.INTER_LINEAR)
        return img, (size[0] / w * px_per_cm[0], size[1] / h * px_per_cm[1])

    def segment(self, image_bgr: np.ndarray, px_per_cm: float | tuple[float, float],
                prior: LocationPrior | None = None, batch_tiles: int = 4) -> Segmentation:
        """Label an overhead BGR image whose scale is `px_per_cm` (one value, or x and y)."""
        if image_bgr is None or image_bgr.ndim != 3 or image_bgr.shape[2] != 3 or \
                image_bgr.dtype != np.uint8 or min(image_bgr.shape[:2]) < 8:
            shape = None if image_bgr is None else (image_bgr.shape, image_bgr.dtype)
            raise ValueError(f"segmentation needs an 8-bit BGR image, got {shape}")
        scale = (px_per_cm, px_per_cm) if np.isscalar(px_per_cm) else tuple(px_per_cm)
        img, model_scale = self.to_model_scale(image_bgr, scale)  # type: ignore[arg-type]
        rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
        norm = (rgb - np.array(self.card.normalisation.mean, np.float32)) / np.array(
            self.card.normalisation.std, np.float32)
        labels = self._label_bands(norm.transpose(2, 0, 1), model_scale, prior, batch_tiles)
        return Segmentation(labels, model_scale)

    def _label_bands(self, chw: np.ndarray, scale: tuple[float, float],
                     prior: LocationPrior | None, batch_tiles: int) -> np.ndarray:
        tile, overlap = self.card.tile_px, self.card.tile_overlap_px
        stride = tile - overlap
        _, h, w = chw.shape
        pad_h, pad_w = max(0, tile - h), max(0, tile - w)
        if pad_h or pad_w:
            chw = np.pad(chw, ((0, 0), (0, pad_h), (0, pad_w)), mode="reflect")
        _, hp, wp = chw.shape
        xs = list(range(0, max(1, wp - tile + 1), stride))
        if xs[-1] + tile < wp:
            xs.append(wp - tile)
        ys = list(range(0, max(1, hp - tile + 1), stride))
        if ys[-1] + tile < hp:
            ys.append(hp - tile)
        labels = np.zeros((h, w), np.uint8)
        c = self.n_classes
        # rolling band buffer: rows [band_top, band_top + tile)
        band_top = ys[0]
        acc = np.zeros((c, tile, wp), np.float32)
        weight = np.zeros((tile, wp), np.float32)
        for k, y in enumerate(ys):
            if y != band_top:  # shift the buffer down to start at y
                shift = y - band_top
                acc[:, :-shift], acc[:, -shift:] = acc[:, shift:], 0.0
                weight[:-shift], weight[-shift:] = weight[shift:], 0.0
                band_top = y
            tiles = [chw[:, y:y + tile, x:x + tile] for x in xs]
            for i in range(0, len(tiles), batch_tiles):
                out = self._run(np.ascontiguousarray(np.stack(tiles[i:i + batch_tiles])))
                for j, x in enumerate(xs[i:i + batch_tiles]):
                    acc[:, :, x:x + tile] += out[j] * self._window
                    weight[:, x:x + tile] += self._window
            done_to = ys[k + 1] if k + 1 < len(ys) else y + tile
            r0, r1 = y, min(done_to, h)
            if r1 > r0:
                rows = r1 - r0
                lik = acc[:, :rows, :w] / np.maximum(weight[:rows, :w], 1e-6)
                if prior is not None:
                    lik = lik * prior.factors(c, (r0, r1), w, scale)
                # card classes are background + catalog order: the index is the label id
                labels[r0:r1] = lik.argmax(axis=0).astype(np.uint8)
        return labels

    async def segment_async(self, image_bgr: np.ndarray, px_per_cm: float | tuple[float, float],
                            prior: LocationPrior | None = None) -> Segmentation:
        """`segment` in a worker thread, off the event loop."""
        return await asyncio.to_thread(self.segment, image_bgr, px_per_cm, prior)
