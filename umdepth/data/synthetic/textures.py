"""Procedural tileable textures and their band-limited (mip-mapped) lookup.

Each texture is zero-mean, unit-variance noise shaped in the Fourier domain (``|f|^-beta``
spectrum, optionally anisotropic), so it tiles seamlessly and is band-limited by construction.
A mip pyramid of 2x2 box averages lets a lookup pick the level whose texel matches the pixel's
footprint on the surface and blend the two nearest levels (trilinear filtering). That keeps far
and grazing surfaces from aliasing and changes the filtered value smoothly with distance, so a
static surface looks the same from frame to frame.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TextureBank", "TEX_ASPHALT", "TEX_PLASTER", "TEX_FOLIAGE", "TEX_STREAKS", "TEX_GRAIN", "N_TEXTURES"]

TEX_ASPHALT, TEX_PLASTER, TEX_FOLIAGE, TEX_STREAKS, TEX_GRAIN = range(5)
N_TEXTURES = 5


def _spectral_noise(
    rng: np.random.Generator, n: int, beta: float, stretch: tuple[float, float] = (1.0, 1.0)
) -> np.ndarray:
    fy = np.fft.fftfreq(n)[:, None] * stretch[0]
    fx = np.fft.fftfreq(n)[None, :] * stretch[1]
    f = np.sqrt(fx * fx + fy * fy)
    f[0, 0] = np.inf
    amp = f ** (-0.5 * beta)
    amp[0, 0] = 0.0
    spec = (rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))) * amp
    img = np.real(np.fft.ifft2(spec))
    return (img - img.mean()) / img.std()


def _normalise(img: np.ndarray) -> np.ndarray:
    return ((img - img.mean()) / img.std()).astype(np.float32)


def make_textures(seed: int, size: int = 256) -> np.ndarray:
    """(N_TEXTURES, size, size) float32 zero-mean unit-variance tileable textures drawn from ``seed``."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E47]))
    out = np.empty((N_TEXTURES, size, size), dtype=np.float32)
    # asphalt: fine grain plus sparse bright aggregate stones
    grain = _spectral_noise(rng, size, 0.7)
    stones = np.maximum(_spectral_noise(rng, size, 0.2) - 1.8, 0.0) * 2.0
    out[TEX_ASPHALT] = _normalise(grain + stones + 0.6 * _spectral_noise(rng, size, 2.0))
    out[TEX_PLASTER] = _normalise(_spectral_noise(rng, size, 1.3) + 0.4 * _spectral_noise(rng, size, 0.4))
    out[TEX_FOLIAGE] = _normalise(np.tanh(1.5 * _spectral_noise(rng, size, 1.1)))
    out[TEX_STREAKS] = _normalise(
        _spectral_noise(rng, size, 1.1, stretch=(1.0, 6.0)) + 0.3 * _spectral_noise(rng, size, 0.3)
    )
    out[TEX_GRAIN] = _normalise(_spectral_noise(rng, size, 0.4))
    return out


class TextureBank:
    """A stack of tileable textures with mip pyramids, looked up with trilinear filtering.

    Args:
        textures: (T, S, S) float32 with S a power of two.
    """

    def __init__(self, textures: np.ndarray):
        t, s, s2 = textures.shape
        if s != s2 or s & (s - 1):
            raise ValueError(f"TextureBank: expected (T, S, S) with S a power of two, got {textures.shape}")
        levels = [textures.astype(np.float32)]
        while levels[-1].shape[-1] > 1:
            a = levels[-1]
            levels.append(0.25 * (a[:, 0::2, 0::2] + a[:, 1::2, 0::2] + a[:, 0::2, 1::2] + a[:, 1::2, 1::2]))
        self.n_textures = t
        self.n_levels = len(levels)
        sizes = np.array([lv.shape[-1] for lv in levels], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum([lv.size for lv in levels])])[:-1]
        # int32 tables: every index fits (the whole stack is a few million texels) and halves the traffic
        self.sizes = sizes.astype(np.int32)
        self.masks = (sizes - 1).astype(np.int32)
        self.areas = (sizes * sizes).astype(np.int32)
        self.offsets = offsets.astype(np.int32)
        self.scales = (sizes / sizes[0]).astype(np.float32)  # level-0 texels -> level texels
        self.flat = np.concatenate([lv.ravel() for lv in levels])

    def _bilinear(self, tex: np.ndarray, u: np.ndarray, v: np.ndarray, level: np.ndarray) -> np.ndarray:
        size = self.sizes[level]
        mask = self.masks[level]
        scale = self.scales[level]
        x = u * scale
        x -= 0.5
        y = v * scale
        y -= 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        x -= x0  # fractional parts
        y -= y0
        xi = x0.astype(np.int32)
        yi = y0.astype(np.int32)
        base = self.areas[level]
        base *= tex
        base += self.offsets[level]
        c0 = xi & mask
        xi += 1
        c1 = xi & mask
        r0 = yi & mask
        r0 *= size
        r0 += base
        yi += 1
        yi &= mask
        yi *= size
        yi += base  # row 1
        flat = self.flat
        a = flat[r0 + c0]
        top = flat[r0 + c1]
        top -= a
        top *= x
        top += a
        a = flat[yi + c0]
        bot = flat[yi + c1]
        bot -= a
        bot *= x
        bot += a
        bot -= top
        bot *= y
        bot += top
        return bot

    def lookup(self, tex: np.ndarray | int, u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """Trilinearly filtered texture values.

        Args:
            tex: (N,) int texture index (or a scalar).
            u, v: (N,) texture coordinates in level-0 texels (any real value: the texture tiles).
            footprint: (N,) pixel footprint on the surface in level-0 texels.

        Returns:
            (N,) float32, roughly zero-mean unit-variance at level 0 and smoother at higher levels.
        """
        u = np.asarray(u, dtype=np.float32)
        v = np.asarray(v, dtype=np.float32)
        tex = np.broadcast_to(np.asarray(tex, dtype=np.int32), u.shape)
        lvl = np.log2(np.maximum(np.asarray(footprint, dtype=np.float32), 1.0))
        np.minimum(lvl, self.n_levels - 1.0, out=lvl)
        l0 = lvl.astype(np.int32)
        lvl -= l0  # blend weight
        l1 = np.minimum(l0 + 1, self.n_levels - 1)
        a = self._bilinear(tex, u, v, l0)
        b = self._bilinear(tex, u, v, l1)
        b -= a
        b *= lvl
        b += a
        return b
