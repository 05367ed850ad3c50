"""Camera images of the laser line: what the scanner's camera records for one mirror step.

From the line's true sub-pixel positions (one per image row, ``scanner.simulate``) and the
range of each lit point, an 8-bit image is made with the effects that shape a real
underwater line image:

- the line profile across the row, Gaussian of ``line_sigma_px`` (laser waist plus lens
  blur);
- attenuation: peak irradiance ~ exp(-2 c r) / r^2 for the beam attenuation coefficient c
  (1/m, clear coastal water about 0.2 to 0.4, Mobley 1994) and range r (the light goes out
  and back);
- speckle: the coherent laser's granular pattern, multiplicative, exponentially
  distributed intensity averaged over ``speckle_grains`` grains per pixel (contrast
  1/sqrt(grains));
- back-scatter: light scattered by the water along the beam before it reaches the
  surface; the beam's path projects beside the line, on the side of the laser
  (``backscatter_side``: +1 towards larger u), so it is a dim glow decaying away from the
  line on that side, growing with the water path; and a uniform ambient level;
- auto-exposure, as the camera's: the exposure scales so that the brightest part of the
  image (line, glow and ambient) peaks at ``target_peak_dn``, within ``exposure_range`` (a line far away in turbid water
  stays too dim to detect);
- shot noise (Poisson, at ``electrons_per_dn``), read noise, 8-bit quantisation with
  saturation at 255.

Not for: finding the line in the image (``scanner.line_detect``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.special import erf

from uvms.errors import ConfigError


@dataclasses.dataclass
class LineImageModel:
    """line_sigma_px: px. peak_dn_at_1m: line peak at 1 m in clear water, DN.
    attenuation_per_m: beam attenuation c, 1/m. speckle_grains: speckle grains per pixel.
    backscatter_dn: peak of the glow, DN; backscatter_sigma_px: its width, px.
    ambient_dn: uniform background, DN. electrons_per_dn: camera gain (e-/DN).
    read_noise_dn: 1-sigma read noise, DN. target_peak_dn, exposure_range: auto-exposure
    (relative to the exposure that gives peak_dn_at_1m at 1 m)."""

    line_sigma_px: float = 1.3
    peak_dn_at_1m: float = 200.0
    attenuation_per_m: float = 0.25
    speckle_grains: float = 12.0
    backscatter_dn: float = 1.0
    backscatter_sigma_px: float = 25.0
    backscatter_side: int = 1
    ambient_dn: float = 3.0
    electrons_per_dn: float = 4.0
    read_noise_dn: float = 1.2
    target_peak_dn: float = 200.0  # auto-exposure aims the brightest row here, DN
    exposure_range: tuple = (1.0 / 16.0, 64.0)

    def __post_init__(self):
        for name in ("line_sigma_px", "speckle_grains", "electrons_per_dn", "backscatter_sigma_px"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"line image model: {name} must be positive")

    def peak_dn(self, r: np.ndarray) -> np.ndarray:
        """Line peak (DN, before noise) of points at ranges r (m)."""
        r = np.maximum(np.asarray(r, float), 0.05)
        return self.peak_dn_at_1m * np.exp(-2 * self.attenuation_per_m * (r - 1.0)) / r**2


def render_line(
    model: LineImageModel,
    shape: tuple[int, int],
    uv: np.ndarray,
    ranges: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """An 8-bit image (H, W) of one laser line: true pixels uv (n,2), one per row, and the
    ranges (n,) of their points, m."""
    H, W = shape
    img = np.full((H, W), model.ambient_dn, dtype=float)
    ok = np.isfinite(uv[:, 0]) & np.isfinite(ranges)
    uv, ranges = uv[ok], ranges[ok]
    cols = np.arange(W)
    if len(uv):
        rows = np.clip(np.round(uv[:, 1]).astype(int), 0, H - 1)
        peak = model.peak_dn(ranges)
        water = 1.0 - np.exp(-model.attenuation_per_m * ranges)
        glow_peak = model.backscatter_dn * water / 0.25
        brightest = np.max(peak + glow_peak) + model.ambient_dn
        lo_e, hi_e = model.exposure_range
        exposure = float(np.clip(model.target_peak_dn / brightest, lo_e, hi_e))
        peak = peak * exposure
        img *= exposure
        half = int(np.ceil(4 * model.line_sigma_px)) + 1
        centre = np.round(uv[:, 0]).astype(int)
        offs = np.arange(-half, half + 1)
        cc = centre[:, None] + offs[None, :]
        inside = (cc >= 0) & (cc < W)
        # Pixel-integrated Gaussian: the profile averaged over each pixel's width.
        s = model.line_sigma_px * np.sqrt(2)
        lo = (cc - 0.5 - uv[:, :1]) / s
        hi = (cc + 0.5 - uv[:, :1]) / s
        prof = 0.5 * (erf(hi) - erf(lo)) * np.sqrt(2 * np.pi) * model.line_sigma_px
        speckle = rng.gamma(model.speckle_grains, 1.0 / model.speckle_grains, size=prof.shape)
        val = peak[:, None] * prof * speckle
        rr = np.broadcast_to(rows[:, None], cc.shape)
        np.add.at(img, (rr[inside], cc[inside]), val[inside])
        # Back-scatter: a glow beside the line, on the laser's side, fading away from it.
        # (x e^(1-x), x = distance / sigma: it rises from the line, peaks sigma away, fades.)
        x = np.maximum(model.backscatter_side * (cols[None, :] - uv[:, :1]), 0.0)
        x = x / model.backscatter_sigma_px
        glow = x * np.exp(1.0 - x)
        img[rows] += exposure * glow * glow_peak[:, None]
    electrons = rng.poisson(np.maximum(img, 0) * model.electrons_per_dn)
    dn = electrons / model.electrons_per_dn + rng.normal(0.0, model.read_noise_dn, img.shape)
    return np.clip(np.round(dn), 0, 255).astype(np.uint8)
