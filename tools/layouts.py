"""Writers of every capture layout of SCENE_FORMAT.md, fed one frame at a time.

Each writer gets the frame index (capture order), the 8-bit RGB image, the 8-bit mask (or
None), the AR camera-to-world pose in OpenCV axes and a sharpness score, and returns the
scene-relative paths it wrote (recorded in gt.json).  Poses are converted here to what
each format stores: OpenGL camera axes for transforms/polycam/record3d, OpenCV camera
axes for stray (as the Stray Scanner app writes them).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

# OpenCV camera axes <-> OpenGL camera axes (the same flip both ways)
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])

FPS = 30


@dataclass(frozen=True)
class CaptureInfo:
    width: int
    height: int
    n_frames: int
    fx: float
    """AR-reported intrinsics (pixels, COLMAP pixel-centre convention)."""
    fy: float
    cx: float
    cy: float
    jpeg_quality: int = 92

    def k(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


def _save_jpeg(path: Path, img: np.ndarray, quality: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path, format="JPEG", quality=quality)


def _save_png(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path, format="PNG", optimize=False)


def _gl(c2w_cv: np.ndarray) -> np.ndarray:
    return c2w_cv @ CV_TO_GL


def _quat_xyzw(c2w: np.ndarray) -> list[float]:
    q = Rotation.from_matrix(c2w[:3, :3]).as_quat()  # scalar last: x, y, z, w
    if q[3] < 0:  # one hemisphere, so consecutive quaternions don't flip sign
        q = -q
    return [float(v) for v in q]


def _f(v: float) -> str:
    return f"{float(v):.9g}"


class LayoutWriter:
    """Base writer: subclasses set `name` and implement `add` (and `close` if needed)."""

    name = ""

    def __init__(self, root: Path, info: CaptureInfo):
        self.root = Path(root)
        self.info = info
        self.root.mkdir(parents=True, exist_ok=True)

    def add(self, index: int, image: np.ndarray, mask: np.ndarray | None, c2w_cv: np.ndarray,
            blur_score: float) -> dict:
        raise NotImplementedError

    def close(self) -> None:
        """Write the files that need every frame."""

    def _save(self, stem: str, image: np.ndarray, mask: np.ndarray | None) -> dict:
        """images/<stem>.jpg and masks/<stem>.png: their paths relative to the scene."""
        out = {"image": f"images/{stem}.jpg", "mask": None}
        _save_jpeg(self.root / out["image"], image, self.info.jpeg_quality)
        if mask is not None:
            out["mask"] = f"masks/{stem}.png"
            _save_png(self.root / out["mask"], mask)
        return out

    def abort(self) -> None:
        """Release open resources after a failure (the caller removes the folder)."""


class NativeWriter(LayoutWriter):
    """images/frame_0000.jpg, masks/frame_0000.png, locations.txt, intrinsics.txt."""

    name = "native"

    def __init__(self, root: Path, info: CaptureInfo):
        super().__init__(root, info)
        self.lines: list[str] = []

    def add(self, index, image, mask, c2w_cv, blur_score):
        stem = f"frame_{index:04d}"
        _save_jpeg(self.root / "images" / f"{stem}.jpg", image, self.info.jpeg_quality)
        out = {"image": f"images/{stem}.jpg", "mask": None}
        if mask is not None:
            _save_png(self.root / "masks" / f"{stem}.png", mask)
            out["mask"] = f"masks/{stem}.png"
        c = c2w_cv[:3, 3]
        self.lines.append(f"{stem}.jpg {_f(c[0])} {_f(c[1])} {_f(c[2])}")
        return out

    def close(self):
        (self.root / "locations.txt").write_text(
            "# AR camera centres: <image file name> X Y Z (metres, world +y up)\n"
            + "\n".join(self.lines) + "\n")
        i = self.info
        (self.root / "intrinsics.txt").write_text(
            "# fx fy cx cy (pixels, AR-reported)\n"
            f"{_f(i.fx)} {_f(i.fy)} {_f(i.cx)} {_f(i.cy)}\n")


class TransformsWriter(LayoutWriter):
    """nerfstudio transforms.json with shared PINHOLE intrinsics and OpenGL c2w matrices."""

    name = "transforms"

    def __init__(self, root: Path, info: CaptureInfo):
        super().__init__(root, info)
        self.frames: list[dict] = []

    def add(self, index, image, mask, c2w_cv, blur_score):
        out = self._save(f"frame_{index:04d}", image, mask)
        frame = {"file_path": out["image"]}
        if out["mask"] is not None:
            frame["mask_path"] = out["mask"]
        frame["transform_matrix"] = _gl(c2w_cv).tolist()
        self.frames.append(frame)
        return out

    def close(self):
        i = self.info
        doc = {"camera_model": "PINHOLE", "fl_x": i.fx, "fl_y": i.fy, "cx": i.cx, "cy": i.cy,
               "w": i.width, "h": i.height, "frames": self.frames}
        (self.root / "transforms.json").write_text(json.dumps(doc, indent=2) + "\n")


class PolycamWriter(LayoutWriter):
    """keyframes/images/<ts>.jpg + keyframes/cameras/<ts>.json (t_00..t_23, OpenGL c2w)."""

    name = "polycam"
    base_ts = 51_204_117_000
    step_ts = 333_333

    def add(self, index, image, mask, c2w_cv, blur_score):
        ts = self.base_ts + index * self.step_ts
        kf = self.root / "keyframes"
        _save_jpeg(kf / "images" / f"{ts}.jpg", image, self.info.jpeg_quality)
        i = self.info
        cam = {"fx": i.fx, "fy": i.fy, "cx": i.cx, "cy": i.cy, "width": i.width,
               "height": i.height, "blur_score": blur_score}
        m = _gl(c2w_cv)
        for r in range(3):
            for c in range(4):
                cam[f"t_{r}{c}"] = float(m[r, c])
        (kf / "cameras").mkdir(parents=True, exist_ok=True)
        (kf / "cameras" / f"{ts}.json").write_text(json.dumps(cam, indent=2) + "\n")
        out = {"image": f"keyframes/images/{ts}.jpg", "mask": None, "timestamp": ts}
        if mask is not None:
            _save_png(self.root / "masks" / f"{ts}.png", mask)
            out["mask"] = f"masks/{ts}.png"
        return out


class Record3dWriter(LayoutWriter):
    """rgb/<n>.jpg + metadata.json (K column-major, poses [qx,qy,qz,qw,tx,ty,tz] OpenGL c2w)."""

    name = "record3d"

    def __init__(self, root: Path, info: CaptureInfo):
        super().__init__(root, info)
        self.poses: list[list[float]] = []

    def add(self, index, image, mask, c2w_cv, blur_score):
        _save_jpeg(self.root / "rgb" / f"{index}.jpg", image, self.info.jpeg_quality)
        m = _gl(c2w_cv)
        self.poses.append(_quat_xyzw(m) + [float(v) for v in m[:3, 3]])
        out = {"image": f"rgb/{index}.jpg", "mask": None}
        if mask is not None:
            _save_png(self.root / "masks" / f"{index}.png", mask)
            out["mask"] = f"masks/{index}.png"
        return out

    def close(self):
        i = self.info
        doc = {"w": i.width, "h": i.height, "K": [float(v) for v in i.k().T.ravel()],
               "fps": FPS, "poses": self.poses}
        (self.root / "metadata.json").write_text(json.dumps(doc) + "\n")


class StrayWriter(LayoutWriter):
    """rgb.mp4 (H.264 yuv420p) + odometry.csv (c2w, OpenCV camera axes) + camera_matrix.csv."""

    name = "stray"

    def __init__(self, root: Path, info: CaptureInfo):
        super().__init__(root, info)
        import av  # only this layout needs it

        self.container = av.open(str(self.root / "rgb.mp4"), mode="w")
        self.stream = self.container.add_stream("libx264", rate=FPS)
        self.stream.width, self.stream.height = info.width, info.height
        self.stream.pix_fmt = "yuv420p"
        # identical frames must give identical bytes: x264's macroblock-tree rate control
        # was seen to vary run to run (even single-threaded), so it is off. CRF 10, near
        # lossless: at CRF 16 the layout test's Stray frames moved its SfM scale by ~0.25 %
        # (a hull 0.8 % smaller from the same masks), which is the encoder, not the loader
        self.stream.options = {"crf": "10", "preset": "medium", "threads": "1",
                               "x264-params": "mbtree=0"}
        self.rows: list[str] = []
        self._av = av

    def add(self, index, image, mask, c2w_cv, blur_score):
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        frame.pts = index
        for packet in self.stream.encode(frame):
            self.container.mux(packet)
        # the app writes q_WA * q_AC, q_AC a half turn about x (OdometryEncoder.swift in
        # strayrobots/scanner): ARKit's pose turned into OpenCV camera axes
        q = _quat_xyzw(c2w_cv)
        t = c2w_cv[:3, 3]
        self.rows.append(", ".join([f"{index / FPS:.6f}", str(index), _f(t[0]), _f(t[1]),
                                    _f(t[2]), _f(q[0]), _f(q[1]), _f(q[2]), _f(q[3])]))
        out = {"image": "rgb.mp4", "video_frame": index, "mask": None}
        if mask is not None:
            _save_png(self.root / "masks" / f"frame_{index:05d}.png", mask)
            out["mask"] = f"masks/frame_{index:05d}.png"
        return out

    def close(self):
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()
        (self.root / "odometry.csv").write_text(
            "timestamp, frame, x, y, z, qx, qy, qz, qw\n" + "\n".join(self.rows) + "\n")
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(
            [[_f(v) for v in row] for row in self.info.k()])
        (self.root / "camera_matrix.csv").write_text(buf.getvalue())

    def abort(self):
        try:
            self.container.close()
        except Exception:  # noqa: BLE001 - already failing; the folder is removed anyway
            pass


class MtfWriter(LayoutWriter):
    """Original/frame_0001_original.jpg + Mask/..._segmented_mask.jpg; no poses, no intrinsics."""

    name = "mtf"

    def add(self, index, image, mask, c2w_cv, blur_score):
        stem = f"frame_{index + 1:04d}_original"
        _save_jpeg(self.root / "Original" / f"{stem}.jpg", image, self.info.jpeg_quality)
        out = {"image": f"Original/{stem}.jpg", "mask": None}
        if mask is not None:
            # MTF masks are binary JPEGs, 255 = food, whatever the item
            binary = np.where(mask > 0, 255, 0).astype(np.uint8)
            _save_jpeg(self.root / "Mask" / f"{stem}_segmented_mask.jpg", binary, 95)
            out["mask"] = f"Mask/{stem}_segmented_mask.jpg"
        return out


# ------------------------------------------------- variants as other tools write them

# nerfstudio's polycam_to_json: new world rows = old rows (2, 0, 1), so ARKit's +y up is +z
_NS_POLYCAM_ROWS = [2, 0, 1]


def _jitter(index: int, info: CaptureInfo) -> np.ndarray:
    """Deterministic per-frame intrinsics jitter (AR apps re-report K every frame): up to
    1.5 px per 1000 px of image width, Polycam's 1-2 px on its ~1400 px frames."""
    px = 1.5 * info.width / 1000
    return np.random.default_rng([7, index]).uniform(-px, px, 4)


class NsPolycamWriter(LayoutWriter):
    """transforms.json as `ns-process-data polycam` writes it: per-frame fl_x/fl_y/cx/cy/w/h
    (with Polycam's 1-2 px jitter), world rows reordered to +z up, orientation_override."""

    name = "ns-polycam"

    def __init__(self, root: Path, info: CaptureInfo):
        super().__init__(root, info)
        self.frames: list[dict] = []

    def add(self, index, image, mask, c2w_cv, blur_score):
        out = self._save(f"frame_{index + 1:05d}", image, mask)
        i, j = self.info, _jitter(index, self.info)
        m = _gl(c2w_cv)[[*_NS_POLYCAM_ROWS, 3]]
        frame = {"fl_x": i.fx + j[0], "fl_y": i.fx + j[0], "cx": i.cx + j[2], "cy": i.cy + j[3],
                 "w": i.width, "h": i.height, "file_path": "./" + out["image"],
                 "transform_matrix": m.tolist()}
        if out["mask"] is not None:
            frame["mask_path"] = out["mask"]
        self.frames.append(frame)
        return out

    def close(self):
        doc = {"camera_model": "OPENCV", "orientation_override": "none", "frames": self.frames}
        (self.root / "transforms.json").write_text(json.dumps(doc, indent=4) + "\n")


# an arbitrary similarity, as a COLMAP solve leaves the world: poses in units of 1/3.7 m
NS_COLMAP_SCALE = 3.7
_NS_COLMAP_ROT = Rotation.from_euler("xyz", [25.0, -70.0, 140.0], degrees=True).as_matrix()
_NS_COLMAP_T = np.array([0.4, -1.3, 2.2])
# nerfstudio's colmap_to_json: world rows (0, 2, 1) with the last negated
NS_APPLIED = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0]])


class NsColmapWriter(LayoutWriter):
    """transforms.json as `ns-process-data images` writes it from a COLMAP model: poses in
    the solve's arbitrary frame and units, applied_transform, colmap_im_id per frame."""

    name = "ns-colmap"

    def __init__(self, root: Path, info: CaptureInfo):
        super().__init__(root, info)
        self.frames: list[dict] = []

    def add(self, index, image, mask, c2w_cv, blur_score):
        out = self._save(f"frame_{index + 1:05d}", image, mask)
        sim = np.eye(4)
        sim[:3, :3] = _NS_COLMAP_ROT
        sim[:3, 3] = _NS_COLMAP_T
        c2w = sim @ c2w_cv
        c2w[:3, 3] *= NS_COLMAP_SCALE
        a = np.vstack([NS_APPLIED, [0, 0, 0, 1]])
        frame = {"file_path": out["image"], "transform_matrix": (a @ _gl(c2w)).tolist(),
                 "colmap_im_id": index + 1}
        if out["mask"] is not None:
            frame["mask_path"] = out["mask"]
        self.frames.append(frame)
        return out

    def close(self):
        i = self.info
        doc = {"w": i.width, "h": i.height, "fl_x": i.fx, "fl_y": i.fy, "cx": i.cx, "cy": i.cy,
               "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "camera_model": "OPENCV",
               "frames": self.frames, "applied_transform": NS_APPLIED.tolist(),
               "ply_file_path": "sparse_pc.ply"}
        (self.root / "transforms.json").write_text(json.dumps(doc, indent=4) + "\n")


class TransformsQuarterWriter(TransformsWriter):
    """transforms.json whose w, h and intrinsics are for images 4x the size of those stored
    (nerfstudio's images_4/ copies listed with the full-size camera)."""

    name = "transforms-quarter"

    def close(self):
        i = self.info
        doc = {"camera_model": "OPENCV", "fl_x": 4 * i.fx, "fl_y": 4 * i.fy,
               "cx": 4 * i.cx, "cy": 4 * i.cy, "w": 4 * i.width, "h": 4 * i.height,
               "distortion_params": [0.0] * 6, "frames": self.frames}
        (self.root / "transforms.json").write_text(json.dumps(doc, indent=2) + "\n")


class TransformsBinaryMaskWriter(TransformsWriter):
    """transforms.json with nerfstudio's 0/1 masks (1 = keep, i.e. the food)."""

    name = "transforms-01"

    def add(self, index, image, mask, c2w_cv, blur_score):
        if mask is not None:
            mask = (mask > 0).astype(np.uint8)
        return super().add(index, image, mask, c2w_cv, blur_score)


class PolycamJitterWriter(PolycamWriter):
    """Polycam raw export whose per-frame K jitters by 1-2 px (as the app reports it)."""

    name = "polycam-jitter"

    def add(self, index, image, mask, c2w_cv, blur_score):
        out = super().add(index, image, mask, c2w_cv, blur_score)
        path = self.root / "keyframes" / "cameras" / f"{out['timestamp']}.json"
        cam = json.loads(path.read_text())
        j = _jitter(index, self.info)
        cam.update(fx=cam["fx"] + j[0], fy=cam["fy"] + j[0], cx=cam["cx"] + j[2],
                   cy=cam["cy"] + j[3])
        path.write_text(json.dumps(cam, indent=2) + "\n")
        return out


class Record3dPerFrameWriter(Record3dWriter):
    """Record3D export with `perFrameIntrinsicCoeffs` ([fx, fy, cx, cy] per frame)."""

    name = "record3d-perframe"

    def close(self):
        super().close()
        path = self.root / "metadata.json"
        doc = json.loads(path.read_text())
        i = self.info
        doc["perFrameIntrinsicCoeffs"] = [
            [float(i.fx + j[0]), float(i.fx + j[0]), float(i.cx + j[2]), float(i.cy + j[3])]
            for j in (_jitter(n, i) for n in range(len(self.poses)))]
        path.write_text(json.dumps(doc) + "\n")


LAYOUTS: dict[str, type[LayoutWriter]] = {
    w.name: w for w in (NativeWriter, TransformsWriter, PolycamWriter, Record3dWriter,
                        StrayWriter, MtfWriter, NsPolycamWriter, NsColmapWriter,
                        TransformsQuarterWriter, TransformsBinaryMaskWriter,
                        PolycamJitterWriter, Record3dPerFrameWriter)
}


def open_layout(name: str, root: Path, info: CaptureInfo) -> LayoutWriter:
    if name not in LAYOUTS:
        raise ValueError(f"unknown layout {name!r}; choose from {', '.join(LAYOUTS)}")
    return LAYOUTS[name](root, info)
