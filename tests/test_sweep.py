import numpy as np
import pytest
from pydantic import ValidationError
from scipy import signal

from roomhear_svc.estimation.toa import direct_index, pick
from roomhear_svc.measurement.sweep import Sweep, SweepConfig, convolve, deconvolve
from sim.acoustics import direct_peak, render_rirs
from tests.helpers import random_layout

FS = 96_000


def _record(h: np.ndarray, sweep: Sweep, snr_db: float | None, peak: np.ndarray, seed: int = 0) -> np.ndarray:
    rec = signal.oaconvolve(h, sweep.signal[None, :], axes=1)
    if snr_db is not None:
        sigma = sweep.config.amplitude * peak / 10 ** (snr_db / 20)
        rec += np.random.default_rng(seed).standard_normal(rec.shape) * sigma[:, None]
    return rec


def test_round_trip_at_40_db_recovers_the_rendered_rir(room65):
    """6 x 5 m, RT60 0.8 s, 96 kHz, recording SNR 40 dB: correlation >= 0.99 over 60 ms, direct TOA <= 0.05 samples."""
    sweep = Sweep()
    rng = np.random.default_rng(21)
    for trial in range(3):
        src, mics = random_layout(room65, rng)
        h = render_rirs(room65, src, mics, FS, 0.12, "pra")
        est = deconvolve(_record(h, sweep, 40.0, direct_peak(room65, src, mics), trial), sweep, h.shape[1])
        n60 = int(0.06 * FS)
        for m in range(4):
            assert np.corrcoef(est[m, :n60], h[m, :n60])[0, 1] >= 0.99
            true = np.linalg.norm(mics[m] - src) / room65.c
            arr = pick(est[m], FS)
            d = direct_index(arr, true, 1e-4)
            assert d is not None and abs(arr.toa_s[d] - true) * FS <= 0.05


def test_harmonic_distortion_lands_before_the_linear_response_and_is_dropped():
    sweep = Sweep(SweepConfig(duration_s=0.5))
    imp = np.zeros((1, 4000))
    imp[0, 500] = 1.0
    x = sweep.signal
    a = sweep.config.amplitude
    distorted = x + 0.1 * (x**2 / a + x**3 / a**2)  # a loudspeaker with audible distortion
    rec = signal.oaconvolve(imp, distorted[None, :], axes=1)
    full = signal.oaconvolve(rec, sweep.inverse[None, :], axes=1)[0]
    lag0 = sweep.inverse.size - 1 + 500
    for order in (2, 3):
        lag = int(round(sweep.harmonic_lag_s(order) * FS))
        win = np.abs(full[lag0 - lag - 200 : lag0 - lag + 200])
        assert np.max(win) > 0.01  # the harmonic's response is where theory puts it
    kept = deconvolve(rec, sweep, 4000)[0]
    clean = deconvolve(signal.oaconvolve(imp, x[None, :], axes=1), sweep, 4000)[0]
    assert np.corrcoef(kept, clean)[0, 1] > 0.999


def test_processing_gain_matches_the_noise_actually_measured():
    sweep = Sweep()
    noise = np.random.default_rng(4).standard_normal((1, sweep.signal.size + 5000))
    out = deconvolve(noise, sweep, 5000)
    measured = -20 * np.log10(sweep.config.amplitude * np.std(out))
    assert measured == pytest.approx(sweep.processing_gain_db, abs=0.3)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"f_stop_hz": 50_000}, "f_stop_hz"),
        ({"f_start_hz": 30_000}, "f_start_hz"),
        ({"f_start_hz": -1}, "f_start_hz"),
        ({"duration_s": 0.01}, "duration_s"),
        ({"fade_in_s": 0.3, "fade_out_s": 0.3}, "fade_in_s"),
        ({"fs_hz": 1000}, "fs_hz"),
        ({"amplitude": 2.0}, "amplitude"),
        ({"colour": 1}, "colour"),
    ],
)
def test_bad_sweep_parameters_name_the_field(kw, field):
    with pytest.raises(ValidationError) as e:
        SweepConfig(**kw)
    assert field in str(e.value)


def test_too_short_a_recording_is_refused():
    sweep = Sweep(SweepConfig(duration_s=0.2))
    with pytest.raises(ValueError, match="^recording:"):
        deconvolve(np.zeros((4, 100)), sweep, 1000)


@pytest.mark.parametrize("latency", [0, 37])
@pytest.mark.parametrize("tail", [0, 50_000])
def test_the_short_circular_deconvolution_equals_the_full_linear_one(latency, tail):
    """Every kept lag equals the full linear convolution's (no lag wraps), whatever the latency and tail."""
    sweep = Sweep()
    rng = np.random.default_rng(3)
    h = rng.standard_normal((2, 3000)) * np.exp(-np.arange(3000) / 500)
    rec = signal.oaconvolve(h, sweep.signal[None, :], axes=1)
    rec = np.concatenate([np.zeros((2, latency)), rec, 1e-3 * rng.standard_normal((2, tail))], axis=1)
    lag0 = sweep.inverse.shape[0] - 1 + latency
    full = signal.oaconvolve(rec, sweep.inverse[None, :], axes=1)[:, lag0 : lag0 + 3000]
    got = deconvolve(rec, sweep, 3000, latency_samples=latency)
    assert got.shape == full.shape
    assert np.max(np.abs(got - full)) < 1e-12 * np.max(np.abs(full))


def test_convolve_with_the_sweeps_kept_spectrum_equals_direct_convolution():
    sweep = Sweep()
    h = np.random.default_rng(4).standard_normal((3, 2000))
    want = signal.oaconvolve(h, sweep.signal[None, :], axes=1)
    for got in (convolve(h, sweep.signal, sweep), convolve(h, sweep.signal)):
        assert got.shape == want.shape
        assert np.max(np.abs(got - want)) < 1e-12 * np.max(np.abs(want))
