"""The error bound of a depth view: per pixel, the patch of true surface its sample stands for
(:class:`datagen.world.observed.ObservedSurface`), so that the patches together cover the seen surface.

A pixel images the surface inside its cone (±½ px about its centre). On a plane that patch is the
quadrilateral whose corners are where the rays through the pixel's corners meet the plane; along a
line of pixels inverse depth is affine in the image coordinate, so the depth at a corner is the
harmonic mean of the sample's and its diagonal neighbour's (or extrapolated from the opposite neighbour
where the surface ends at this pixel). A patch is that quadrilateral, thickened along the surface
normal by half of how far the 8 neighbours leave the sample's tangent plane (a crease anywhere between a
sample and its neighbour leaves the plane by at most half as much halfway there), and in every
direction by :func:`depth_error`: the depth buffer's step and the millimetre rounding.

Neighbours count as the same surface when they are closer than ``JUMP`` times the spacing a
fronto-parallel surface would have: a surface seen at more than ~80° from its normal reads as a depth
discontinuity. A corner with neither neighbour on its diagonal goes where its ray meets the sample's
tangent plane; where there is none (no normal, or a grazing ray) it goes on its ray at the sample's
depth, and the patch is a sliver of the pixel's cone reaching half the largest spacing still counted as
one surface in front of the sample and behind it. At an edge (a line with a neighbour missing) the
surface may turn away within the pixel, as a cylinder does at its silhouette: the patch also reaches
that far behind the sample along its ray.

At 256² and 75° a fronto-parallel surface 1 m away gets patches of ±3 mm (pixel footprint 6.0 mm) and
1.3 mm of thickness (0.7 mm at 0.5 m, 2.2 mm at 1.5 m); a slanted one longer patches along its slope,
not thicker. Cylinders are rendered as polygons about them: what a view sees of one lies outside it,
on the safe side.
"""

from __future__ import annotations

import numpy as np
from numba import njit

JUMP = 1.0 / np.cos(np.radians(80.0))  # ≈ 5.8: farther neighbours than this × the fronto-parallel spacing
ROUNDING = 5e-4  # m: the stored depth is rounded to whole millimetres
# The renderer's depth buffer holds 16-bit fractions of the clip range (EGL; measured: every depth of an EGL
# view sits on that grid), so its step is z² (far − near) / (far · near · 2¹⁶) at depth z: 0.76 mm at 1 m.
BUFFER_BITS = 16


def sample_patches(depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray) -> tuple[np.ndarray, ...]:
    """The sample of every pixel of ``depth (H, W)`` [m] with a return, in the order of
    :func:`render.cameras.backproject`, with its patch, base frame: ``points (M, 3)`` [m]; ``corners (M, 5, 3)``
    [m] the quadrilateral's corners less the sample, then the reach behind an edge sample and in front of
    a sliver (else zero); unit
    ``normal (M, 3)`` (zero where none could be estimated); ``across (M,)`` [m] the thickness along it;
    ``ball (M,)`` [m] the thickness in every direction."""
    depth = np.ascontiguousarray(depth, np.float64)
    if depth.ndim != 2:
        raise ValueError(f"expected a depth image (H, W), got shape {depth.shape}")
    v, u = np.nonzero(depth > 0)
    out = np.empty((len(v), 26))
    _patches(depth, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), v, u, JUMP, out)
    R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
    corners = out[:, 6:24].reshape(-1, 6, 3) @ R.T
    # an extrapolated corner doubles the depth error it inherits (1.5 / z - 0.5 / z')
    ball = depth_error(depth[v, u]) * (1.0 + out[:, 25])
    return out[:, :3] @ R.T + t, corners, out[:, 3:6] @ R.T, out[:, 24], ball


def depth_error(z: np.ndarray) -> np.ndarray:
    """How far ``(N,)`` stored depths ``z`` [m] may be from the surface along the ray [m]: the millimetre
    rounding and a whole step of the renderer's depth buffer (half a step at the sample, half at the
    neighbours its corners come from)."""
    from render.depth import FAR, NEAR

    z = np.asarray(z, float)
    step = z * z * (FAR - NEAR) / (FAR * NEAR * 2.0 ** BUFFER_BITS)
    return ROUNDING + step


@njit(cache=True)
def _patches(depth, fx, fy, cx, cy, rows, cols, jump, out):
    """Fill ``out (M, 26)`` for the pixels ``(rows, cols)``, camera frame: sample (3), unit normal (3), the
    four corners less the sample, the reach behind an edge and in front of a sliver (18), thickness along
    the normal, 1 where a corner was extrapolated (else 0)."""
    H, W = depth.shape
    # the 8 neighbours as pairs of opposites: - | and the diagonals; the diagonals are the corners' lines
    dvs = np.array([0, 0, 1, -1, 1, -1, 1, -1])
    dus = np.array([1, -1, 0, 0, 1, -1, -1, 1])
    nb = np.empty((8, 3))
    ok = np.empty(8, np.bool_)
    tangent = np.empty((4, 3))
    for m in range(rows.shape[0]):
        v, u = rows[m], cols[m]
        z = depth[v, u]
        px, py, pz = (u - cx) * z / fx, (v - cy) * z / fy, z
        footprint = z / fx
        for k in range(8):
            vv, uu = v + dvs[k], u + dus[k]
            ok[k] = False
            nb[k, 0], nb[k, 1], nb[k, 2] = px, py, pz
            if 0 <= vv < H and 0 <= uu < W and depth[vv, uu] > 0:
                zz = depth[vv, uu]
                x, y = (uu - cx) * zz / fx, (vv - cy) * zz / fy
                d = np.sqrt((x - px) ** 2 + (y - py) ** 2 + (zz - pz) ** 2)
                if d <= jump * np.sqrt(dvs[k] ** 2 + dus[k] ** 2) * footprint:
                    ok[k] = True
                    nb[k, 0], nb[k, 1], nb[k, 2] = x, y, zz
        for li in range(4):  # neighbour to neighbour, or to the sample from its one (there nb = p)
            for x in range(3):
                tangent[li, x] = nb[2 * li, x] - nb[2 * li + 1, x]
        nx, ny, nz = _cross(tangent[0], tangent[1])
        if nx * nx + ny * ny + nz * nz < 1e-24:
            nx, ny, nz = _cross(tangent[2], tangent[3])
        size = np.sqrt(nx * nx + ny * ny + nz * nz)
        across = 0.0
        if size > 1e-12:
            nx, ny, nz = nx / size, ny / size, nz / size
            for k in range(8):  # how far the surface leaves the tangent plane halfway to a neighbour: at most
                if ok[k]:       # half as far as at the neighbour, for a crease anywhere between them
                    dev = abs((nb[k, 0] - px) * nx + (nb[k, 1] - py) * ny + (nb[k, 2] - pz) * nz)
                    across = max(across, 0.5 * dev)
        else:
            nx, ny, nz = 0.0, 0.0, 0.0
        extrapolated = 0.0
        reach = 0.5 * jump * np.sqrt(2.0) * footprint
        edge = False
        for k in range(0, 8, 2):
            edge = edge or not (ok[k] and ok[k + 1])
        # an edge sample's surface may turn away from the camera within its pixel, as steeply as a surface
        # still counted as one: its patch reaches that far behind it along the ray
        ray = reach / np.sqrt(px * px + py * py + pz * pz)
        scale = ray if edge else 0.0
        out[m, 18], out[m, 19], out[m, 20] = px * scale, py * scale, pz * scale
        sliver = False
        for c in range(4):  # corners (u ± ½, v ± ½) on the diagonals: neighbours 4..7
            k = 4 + c
            opposite = k + 1 if k % 2 == 0 else k - 1
            cu, cv = u + 0.5 * dus[k], v + 0.5 * dvs[k]
            inv = -1.0
            if ok[k]:
                inv = 0.5 * (1.0 / z + 1.0 / nb[k, 2])
            elif ok[opposite]:
                inv = 1.5 / z - 0.5 / nb[opposite, 2]
                extrapolated = 1.0
            elif size > 1e-12:  # no neighbour on this diagonal: the corner ray meets the tangent plane
                rx, ry = (cu - cx) / fx, (cv - cy) / fy
                along_ray = (rx * nx + ry * ny + nz) / np.sqrt(rx * rx + ry * ry + 1.0)
                if abs(along_ray) > 1.0 / jump:  # not grazing
                    inv = (rx * nx + ry * ny + nz) / (px * nx + py * ny + pz * nz)
                    extrapolated = 1.0
            zc = 1.0 / inv if inv > 0 else 0.0
            ox, oy, oz = (cu - cx) * zc / fx - px, (cv - cy) * zc / fy - py, zc - pz
            if inv <= 0 or ox * ox + oy * oy + oz * oz > reach * reach:
                # no plane to put this corner on: the corner ray at the sample's depth, and the patch is a
                # sliver of the pixel's cone that far in front of the sample and behind it
                ox, oy, oz = (cu - cx) * z / fx - px, (cv - cy) * z / fy - py, 0.0
                sliver = True
            out[m, 6 + 3 * c], out[m, 7 + 3 * c], out[m, 8 + 3 * c] = ox, oy, oz
        scale = -ray if sliver else 0.0
        out[m, 21], out[m, 22], out[m, 23] = px * scale, py * scale, pz * scale
        if sliver:
            out[m, 18], out[m, 19], out[m, 20] = px * ray, py * ray, pz * ray
        out[m, 0], out[m, 1], out[m, 2] = px, py, pz
        out[m, 3], out[m, 4], out[m, 5] = nx, ny, nz
        out[m, 24], out[m, 25] = across, extrapolated


@njit(cache=True)
def _cross(a, b):
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]
