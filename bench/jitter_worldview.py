"""The attitude oscillation of the WorldView-1 test product and what it would do to band
registration, computed with pbcal's model.

1. The product's attitude samples (ATT, 50 Hz) are turned into camera-frame angles
   relative to the rotation at the scene centre; a least-squares cubic B-spline with knots
   every --smooth s (factors.jitter.AttitudeSpline.fit) is the smooth attitude, the rest is
   the oscillation. Its spectrum over the image's time span +- --margin s gives the
   dominant frequency per axis in --band; a sinusoid at that frequency is fitted
   (amplitude in pixels: angle / IFOV, IFOV = pixel / principal distance).
2. The product's model (its own attitude, oscillation included) against the same model
   with the fitted oscillation removed (factors.jitter.JitteredPlatform with the negated
   sinusoids): ground points along the scene centre column are projected into both, and
   d(L) is the image displacement the oscillation causes at line L. A second band seeing
   the ground dt seconds later sees d(L + dt / |line period|); the band-to-band
   misregistration is RMS_L |d(L + n) - d(L)| and its maximum, for each --offsets dt
   (first order: 2 A |sin(pi f dt)|).

    python bench/jitter_worldview.py [--product tests/data/real/worldview/WV1.XML]
"""

import argparse

import numpy as np

from pbcal.factors.jitter import AttitudeSpline, HarmonicJitter, JITTER, JitteredPlatform
from pbcal.factors.rotation import angles_from_rotation
from pbcal.factors.sensor_model import ImageModel
from pbcal.scenarios.readers.worldview import read_worldview


def oscillation(image, smooth, margin, band):
    model = image.model
    p, cam = model.platform, model.camera
    att = p.attitude
    span = sorted([image.t_first, image.t_first + image.n_lines * cam.line_period])
    t = att.times[(att.times > span[0] - margin) & (att.times < span[1] + margin)]
    R = att.rotation(t)[0] @ p.camera_to_body
    R0 = att.rotation(np.array([np.mean(span)]))[0][0] @ p.camera_to_body
    ang = np.stack(angles_from_rotation(R0.T @ R), 1)
    spline = AttitudeSpline.covering(t[0], t[-1], smooth)
    knots = spline.fit(lambda tt: np.stack([np.interp(tt, t, ang[:, a]) for a in range(3)], 1))
    rest = ang - spline.angles({JITTER: knots}, t)[0]
    ifov = cam.pixel_size / cam.focal_length
    freqs = np.fft.rfftfreq(t.size, t[1] - t[0])
    inside = (freqs >= band[0]) & (freqs <= band[1])
    amps, phases, fs = np.zeros(3), np.zeros(3), np.zeros(3)
    for a in range(3):
        F = np.abs(np.fft.rfft(rest[:, a] * np.hanning(t.size)))
        f = freqs[inside][np.argmax(F[inside])]
        A = np.stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)], 1)
        s, c, _ = np.linalg.lstsq(A, rest[:, a], rcond=None)[0]
        amps[a], phases[a], fs[a] = np.hypot(s, c), np.arctan2(c, s), f
    return t, rest / ifov, fs, amps / ifov, phases, ifov


def misregistration(image, fs, amps_rad, phases, offsets, n=400):
    """RMS and max |d(L + dt/|line period|) - d(L)| (px) per band time offset dt."""
    model = image.model
    cam = model.camera
    # the removal of the fitted oscillation, one sinusoid per axis: -A sin(2 pi f t + p) with the
    # product's time t = t_first + tau (HarmonicJitter runs on tau)
    removed = HarmonicJitter(-np.diag(amps_rad), fs, np.diag(phases + 2 * np.pi * fs * model.platform.t_first))
    smooth = ImageModel(cam, JitteredPlatform(model.platform, removed), model.frame, model.interior)
    state = image.state
    L = np.linspace(0, image.n_lines - 1, n)
    C = np.full(n, (image.n_columns - 1) / 2.0)
    ccd = np.zeros(n, dtype=int)
    X = smooth.image_to_ground(state, ccd, C, L, height=np.full(n, 0.0))
    _, Cp, Lp = model.ground_to_image(state, X)
    d = np.stack([Cp - C, Lp - L], 1)
    out = {}
    for dt in offsets:
        shift = dt / abs(cam.line_period)
        d2 = np.stack([np.interp(L + shift, L, d[:, k]) for k in range(2)], 1)
        ok = L + shift <= L[-1]
        m = np.linalg.norm(d2[ok] - d[ok], axis=1)
        out[dt] = (float(np.sqrt(np.mean(m ** 2))), float(m.max()))
    return d, out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--product", default="tests/data/real/worldview/WV1.XML")
    ap.add_argument("--smooth", type=float, default=0.25, help="knot spacing of the smooth attitude [s]")
    ap.add_argument("--margin", type=float, default=2.0, help="samples beyond the image span [s]")
    ap.add_argument("--band", type=float, nargs=2, default=(2.0, 12.0), help="oscillation band [Hz]")
    ap.add_argument("--offsets", type=float, nargs="+", default=(0.01, 0.03, 0.1, 0.3))
    a = ap.parse_args()
    image = read_worldview(a.product)
    t, rest, fs, amps, phases, ifov = oscillation(image, a.smooth, a.margin, a.band)
    print(f"{a.product}: attitude samples every {t[1] - t[0]:.3f} s, {t.size} over the image +- {a.margin} s; "
          f"IFOV {ifov * 1e6:.3f} urad")
    for k, name in enumerate(("roll", "pitch", "yaw")):
        print(f"  {name:5s}: residual RMS {np.std(rest[:, k]):.3f} px; dominant in {a.band[0]:g}-{a.band[1]:g} Hz: "
              f"{fs[k]:.2f} Hz (period {1 / fs[k]:.3f} s), amplitude {amps[k]:.3f} px")
    d, out = misregistration(image, fs, amps * ifov, phases, a.offsets)
    print(f"  image displacement by the oscillation (pbcal model): RMS {np.sqrt(np.mean(np.sum(d ** 2, 1))):.3f} px")
    for dt, (rms, mx) in out.items():
        print(f"  band time offset {dt:g} s: misregistration RMS {rms:.3f} px, max {mx:.3f} px")


if __name__ == "__main__":
    main()
