"""Preview renders of face meshes and animations (the ``[viz]`` extra: numpy + pillow + matplotlib).

A small software renderer: orthographic camera fitted to the mesh bounds, a vectorised numpy z-buffer
rasteriser (triangles bucketed by screen size, fragments resolved by a depth sort), Gouraud-interpolated
vertex normals with Lambert + a little Blinn specular, and 2x2 supersampling. Coordinates follow the
facemotion convention (x to the subject's left, y up, z out of the face, towards the viewer); units do
not matter (the camera fits the bounds). Images are ``(H, W, 3)`` uint8.

``colors`` (one scalar per vertex, e.g. a per-vertex error in mm) is mapped through a matplotlib
colormap and interpolated over the surface; ``landmarks`` (vertex indices) are drawn as dots (visible
ones filled red, hidden ones as small grey dots). Files are written atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .errors import FaceMotionError, InputError
from .normals import vertex_normals

VIEWS = {"front": 0.0, "three_quarter": -35.0, "side": -90.0}  # yaw in degrees (subject turns to its left)
SKIN = np.array([0.80, 0.68, 0.60])
INSIDE = np.array([0.30, 0.22, 0.22])
BACKGROUND = np.array([1.0, 1.0, 1.0])
_CHUNK = 400_000  # candidate pixels processed at once


def _viz():
    try:
        from PIL import Image, ImageDraw
    except ImportError:  # pragma: no cover - depends on the environment
        raise FaceMotionError("previews need the viz extra: pip install 'facemotion-runtime[viz]'") from None
    return Image, ImageDraw


def _cmap(name: str):
    try:
        import matplotlib
    except ImportError:  # pragma: no cover
        raise FaceMotionError("previews need the viz extra: pip install 'facemotion-runtime[viz]'") from None
    return matplotlib.colormaps[name]


def _rotation(view: str | float) -> np.ndarray:
    if isinstance(view, str):
        if view not in VIEWS:
            raise InputError(f"unknown view '{view}'; use one of {', '.join(VIEWS)}")
        view = VIEWS[view]
    a = np.deg2rad(float(view))
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _check(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise InputError(f"vertices must have shape (N, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InputError("vertices hold NaN or inf; fix the mesh before rendering")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
        raise InputError(f"faces must be (F, 3) triangle indices into {len(v)} vertices, got shape {f.shape}")
    return v, f


def _camera(points: np.ndarray, width: int, height: int, margin: float = 0.06):
    lo, hi = points[:, :2].min(0), points[:, :2].max(0)
    span = np.maximum(hi - lo, 1e-9)
    scale = min(width * (1 - 2 * margin) / span[0], height * (1 - 2 * margin) / span[1])
    centre = (lo + hi) / 2
    return scale, centre


def _project(p: np.ndarray, scale: float, centre: np.ndarray, width: int, height: int) -> np.ndarray:
    x = (p[:, 0] - centre[0]) * scale + width / 2
    y = height / 2 - (p[:, 1] - centre[1]) * scale
    return np.stack([x, y, p[:, 2]], axis=1)


def _rasterise(screen: np.ndarray, faces: np.ndarray, width: int, height: int):
    """Nearest fragment per pixel: (pixel index, triangle index, barycentrics (K, 3))."""
    tri = screen[faces]  # (F, 3, 3)
    x, y = tri[..., 0], tri[..., 1]
    area = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0])
    x0 = np.floor(x.min(1)).astype(np.int64)
    y0 = np.floor(y.min(1)).astype(np.int64)
    ext = np.maximum(np.ceil(x.max(1)) - x0, np.ceil(y.max(1)) - y0).astype(np.int64) + 1
    keep = (np.abs(area) > 1e-12) & (x.max(1) >= 0) & (x.min(1) < width) & (y.max(1) >= 0) & (y.min(1) < height)
    pix, tid, bar, dep = [], [], [], []
    sizes = 2 ** np.ceil(np.log2(np.maximum(ext, 1))).astype(np.int64)
    for s in np.unique(sizes[keep]):
        ids = np.flatnonzero(keep & (sizes == s))
        oy, ox = np.divmod(np.arange(s * s), s)
        per = max(1, _CHUNK // (s * s))
        for a in range(0, len(ids), per):
            t = ids[a:a + per]
            px = x0[t, None] + ox[None]
            py = y0[t, None] + oy[None]
            cx, cy = px + 0.5, py + 0.5
            xt, yt = x[t], y[t]
            w0 = (xt[:, 1, None] - cx) * (yt[:, 2, None] - cy) - (xt[:, 2, None] - cx) * (yt[:, 1, None] - cy)
            w1 = (xt[:, 2, None] - cx) * (yt[:, 0, None] - cy) - (xt[:, 0, None] - cx) * (yt[:, 2, None] - cy)
            ar = area[t, None]
            b0, b1 = w0 / ar, w1 / ar
            b2 = 1.0 - b0 - b1
            inside = (b0 >= -1e-9) & (b1 >= -1e-9) & (b2 >= -1e-9)
            inside &= (px >= 0) & (px < width) & (py >= 0) & (py < height)
            r, c = np.nonzero(inside)
            if len(r) == 0:
                continue
            bb = np.stack([b0[r, c], b1[r, c], b2[r, c]], axis=1)
            pix.append(py[r, c] * width + px[r, c])
            tid.append(t[r])
            bar.append(bb)
            dep.append((bb * tri[t[r], :, 2]).sum(1))
    if not pix:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), area
    pix, tid, bar, dep = (np.concatenate(a) for a in (pix, tid, bar, dep))
    order = np.lexsort((-dep, pix))
    first = np.ones(len(order), bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    sel = order[first]
    return pix[sel], tid[sel], bar[sel], area


def render(vertices: np.ndarray, faces: np.ndarray, *, size: tuple[int, int] = (384, 384),
           view: str | float = "front", colors: np.ndarray | None = None,
           landmarks: np.ndarray | None = None, cmap: str = "viridis", vmin: float | None = None,
           vmax: float | None = None, fit: np.ndarray | None = None, supersample: int = 2) -> np.ndarray:
    """Render a triangle mesh to an ``(H, W, 3)`` uint8 image; ``size`` is (width, height).

    ``fit`` (points (K, 3), e.g. all frames of an animation) fixes the camera bounds; by default the
    camera fits ``vertices``.
    """
    v, f = _check(vertices, faces)
    width, height = int(size[0]), int(size[1])
    ss = max(1, int(supersample))
    W, H = width * ss, height * ss
    rot = _rotation(view)
    p = v @ rot.T
    fit_pts = p if fit is None else np.asarray(fit, dtype=np.float64).reshape(-1, 3) @ rot.T
    scale, centre = _camera(fit_pts, W, H)
    screen = _project(p, scale, centre, W, H)
    pix, tid, bar, area = _rasterise(screen, f, W, H)
    normals = vertex_normals(p, f)
    n = np.einsum("kj,kjc->kc", bar, normals[f[tid]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    back = area[tid] > 0  # screen y points down, so front faces have negative signed area
    n[back] *= -1
    light = np.array([-0.35, 0.45, 1.0])
    light /= np.linalg.norm(light)
    lam = np.clip(n @ light, 0, 1)
    fill = np.clip(n @ np.array([0.6, -0.2, 0.8]) / 1.02, 0, 1)
    half = light + np.array([0.0, 0.0, 1.0])
    half /= np.linalg.norm(half)
    spec = np.clip(n @ half, 0, 1) ** 24
    if colors is not None:
        c = np.asarray(colors, dtype=np.float64).reshape(-1)
        if len(c) != len(v):
            raise InputError(f"colors must hold one value per vertex ({len(v)}), got {len(c)}")
        lo = np.nanmin(c) if vmin is None else vmin
        hi = np.nanmax(c) if vmax is None else vmax
        rgb_v = _cmap(cmap)(np.clip((c - lo) / max(hi - lo, 1e-12), 0, 1))[:, :3]
        base = np.einsum("kj,kjc->kc", bar, rgb_v[f[tid]])
        shade = (0.55 + 0.45 * lam)[:, None]
        rgb = base * shade
    else:
        shade = (0.18 + 0.72 * lam + 0.18 * fill)[:, None]
        rgb = SKIN[None] * shade + 0.12 * spec[:, None]
    rgb[back] = INSIDE[None] * (0.5 + 0.5 * lam[back, None])
    img = np.tile(BACKGROUND, (H * W, 1))
    img[pix] = np.clip(rgb, 0, 1)
    img = img.reshape(H, W, 3)
    if ss > 1:
        img = img.reshape(height, ss, width, ss, 3).mean(axis=(1, 3))
    out = (img * 255 + 0.5).astype(np.uint8)
    if landmarks is not None:
        out = _draw_landmarks(out, screen / ss, np.asarray(landmarks, dtype=np.int64), pix, tid, bar, f, W)
    return out


def _draw_landmarks(img, screen, idx, pix, tid, bar, faces, W_ss):
    Image, ImageDraw = _viz()
    if idx.min() < 0 or idx.max() >= len(screen):
        raise InputError(f"landmark indices must lie in [0, {len(screen)})")
    ss = W_ss // img.shape[1]
    zbuf = np.full(W_ss * img.shape[0] * ss, -np.inf)
    zbuf[pix] = (bar * screen[faces[tid], 2]).sum(1)
    span = np.ptp(screen[:, 2]) + 1e-9
    im = Image.fromarray(img)
    draw = ImageDraw.Draw(im)
    r = max(2.0, img.shape[1] / 150)
    for x, y, z in screen[idx]:
        px = int(np.clip(x * ss, 0, W_ss - 1))
        py = int(np.clip(y * ss, 0, img.shape[0] * ss - 1))
        visible = z >= zbuf[py * W_ss + px] - 0.02 * span
        if visible:
            draw.ellipse([x - r, y - r, x + r, y + r], fill=(220, 30, 30), outline=(255, 255, 255))
        else:
            draw.ellipse([x - r / 2, y - r / 2, x + r / 2, y + r / 2], fill=(120, 120, 120))
    return np.asarray(im)


def save_png(image: np.ndarray, path: str | os.PathLike) -> Path:
    """Write an (H, W, 3) uint8 image as PNG, atomically."""
    Image, _ = _viz()
    path = Path(path)
    with atomic_path(path) as tmp:
        Image.fromarray(np.asarray(image, dtype=np.uint8)).save(tmp, format="PNG", optimize=True)
    return path


def _frames(frames_vertices: np.ndarray) -> np.ndarray:
    fv = np.asarray(frames_vertices, dtype=np.float64)
    if fv.ndim != 3 or fv.shape[-1] != 3 or len(fv) == 0:
        raise InputError(f"frames must have shape (T, N, 3), got {fv.shape}")
    return fv


def save_gif(frames_vertices: np.ndarray, faces: np.ndarray, path: str | os.PathLike, fps: float = 15.0,
             **render_kw) -> Path:
    """Render frames (T, N, 3) with one fixed camera and write an animated, looping GIF."""
    Image, _ = _viz()
    fv = _frames(frames_vertices)
    render_kw.setdefault("fit", fv.reshape(-1, 3))
    images = [Image.fromarray(render(v, faces, **render_kw)) for v in fv]
    path = Path(path)
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=max(20, int(round(1000 / fps))), loop=0)
    return path


def contact_sheet(frames_vertices: np.ndarray, faces: np.ndarray, path: str | os.PathLike, cols: int = 6,
                  step: int | None = None, labels: list[str] | None = None, **render_kw) -> Path:
    """A PNG grid of frames (every ``step``-th; by default about ``2 * cols`` frames), optionally labelled."""
    Image, ImageDraw = _viz()
    fv = _frames(frames_vertices)
    if step is None:
        step = max(1, int(np.ceil(len(fv) / (2 * cols))))
    picks = np.arange(0, len(fv), step)
    if labels is not None and len(labels) != len(fv):
        raise InputError(f"labels must name every frame ({len(fv)}), got {len(labels)}")
    render_kw.setdefault("size", (256, 256))
    render_kw.setdefault("fit", fv[picks].reshape(-1, 3))
    tiles = [render(fv[i], faces, **render_kw) for i in picks]
    th, tw = tiles[0].shape[:2]
    label_h = 18 if labels is not None else 0
    cols = max(1, min(cols, len(tiles)))
    rows = int(np.ceil(len(tiles) / cols))
    sheet = Image.new("RGB", (cols * tw, rows * (th + label_h)), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for k, (i, tile) in enumerate(zip(picks, tiles)):
        r, c = divmod(k, cols)
        sheet.paste(Image.fromarray(tile), (c * tw, r * (th + label_h) + label_h))
        if labels is not None:
            draw.text((c * tw + 4, r * (th + label_h) + 3), str(labels[i]), fill=(20, 20, 20))
    path = Path(path)
    with atomic_path(path) as tmp:
        sheet.save(tmp, format="PNG", optimize=True)
    return path
