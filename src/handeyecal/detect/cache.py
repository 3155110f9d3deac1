"""On-disk cache of detections, so that a re-run does not detect again.

One JSON file per (image content, target, detector version). The key is the SHA-256 of

    image bytes digest | target.to_dict() as sorted JSON | DETECTOR_VERSION

so a renamed or copied image is still a hit, and changing the target or the detector code invalidates the entry.
Failed detections are cached too (with their reason). Files are written atomically (temporary file + rename), so
parallel writers and interrupted runs never leave a half-written entry; an unreadable entry is treated as a miss.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

from ..camera import CameraModel
from ..targets import TargetSpec
from .detectors import DETECTOR_VERSION, Detection

__all__ = ["DetectionCache", "file_digest"]


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 hex digest of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class DetectionCache:
    """A folder of cached :class:`Detection` results.

    Parameters
    ----------
    cache_dir : str or Path
        Created if missing.
    """

    def __init__(self, cache_dir: str | os.PathLike[str]) -> None:
        self.dir = Path(cache_dir)
        self.dir.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def key(image_digest: str, target: TargetSpec, camera: CameraModel | None = None) -> str:
        """Cache key of an image (its content digest) detected with ``target`` (and ``camera``, when the detector
        was given one) by this detector version."""
        inputs: dict = {"target": target.to_dict()}
        if camera is not None:
            inputs["camera"] = camera.to_dict()
        spec = json.dumps(inputs, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(f"{image_digest}|{spec}|{DETECTOR_VERSION}".encode()).hexdigest()

    def _path(self, key: str) -> Path:
        return self.dir / f"{key}.json"

    def load(self, key: str, image: str) -> Detection | None:
        """The cached detection for ``key``, attributed to ``image``; None on a miss or an unreadable entry."""
        path = self._path(key)
        try:
            with open(path, encoding="utf-8") as f:
                payload = json.load(f)
            if payload.get("detector_version") != DETECTOR_VERSION:
                return None
            return Detection.from_dict(payload["detection"]).with_image(image)
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def store(self, key: str, detection: Detection, target: TargetSpec, image_digest: str) -> None:
        """Write ``detection`` under ``key`` atomically."""
        payload = {
            "detector_version": DETECTOR_VERSION,
            "image_sha256": image_digest,
            "target": target.to_dict(),
            "detection": detection.to_dict(),
        }
        fd, tmp = tempfile.mkstemp(dir=self.dir, prefix=".tmp-", suffix=".json")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(payload, f)
            os.replace(tmp, self._path(key))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
