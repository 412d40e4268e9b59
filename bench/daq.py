"""Codec throughput: HG1700-style serial encode/decode, CAN profile encode/decode, NMEA/UBX generation.

    python -m bench.daq [--quick] [--json] [--runs N]

Data: one hour of 600 Hz slots (2.16 M serial messages: 1.8 M control + 0.36 M inertial;
1.44 M CAN inertial frames; 36 000 GNSS epochs at 10 Hz); ``--quick``: six minutes. NMEA: the numba path, plus
the 1 h render case (always the full hour; wall and CPU) and the old per-sentence
formatter (the test oracle) on six minutes.
Each figure is the median of ``--runs`` runs (default 5, quick 3) after one warm-up run
(numba compilation is cached on disk and excluded). Streaming decode feeds 4 KiB chunks.
"""

from __future__ import annotations

import argparse
import datetime as dt
import time
from collections.abc import Callable

import numpy as np

from bench._timing import emit, median_time
from daq.can_profile import CanProfile
from daq.gps_time import gps_from_datetime
from daq.hg1700 import Hg1700Decoder, decode_buffer, encode_frames, n_inertial
from daq.nmea import SENTENCES, _nmea_sentences_reference, nmea_sentences
from daq.ubx import ubx_nav_pvt


def _median_s(fn: Callable[[], object], runs: int, clock: Callable[[], float] = time.perf_counter) -> float:
    fn()  # warm-up
    return median_time(fn, runs, clock)[0]


def run(quick: bool = False, runs: int | None = None) -> dict[str, float | int | str]:
    runs = runs or (3 if quick else 5)
    seconds = 360 if quick else 3600
    n = 600 * seconds
    m = n_inertial(0, n)
    rng = np.random.default_rng(2026)
    rate = rng.normal(0, 0.5, (n, 3))
    acc = rng.normal(0, 5, (n, 3)) + np.array([0, 0, 9.81])
    dth = rng.normal(0, 5e-3, (m, 3))
    dv = rng.normal(0, 5e-2, (m, 3)) + np.array([0, 0, 0.0981])

    t_enc = _median_s(lambda: encode_frames(rate, acc, dth, dv), runs)
    buf, _ = encode_frames(rate, acc, dth, dv)
    t_dec = _median_s(lambda: decode_buffer(buf), runs)
    _, stats = decode_buffer(buf)
    assert stats.frames == n and stats.checksum_errors == 0

    chunk = 4096

    def stream() -> int:
        d = Hg1700Decoder()
        k = 0
        for i in range(0, len(buf), chunk):
            k += len(d.feed(buf[i : i + chunk]))
        return k + len(d.finish())

    t_stream = _median_s(stream, max(1, runs // 2) if not quick else runs)

    prof = CanProfile()
    t_can_enc = _median_s(lambda: prof.encode_inertial(dth, dv), runs)
    cf = prof.encode_inertial(dth, dv)
    t_can_dec = _median_s(lambda: prof.decode_inertial(cf), runs)

    e = 10 * seconds
    t0 = gps_from_datetime(dt.datetime(2026, 6, 1, 12))
    tg = t0 + np.arange(e, dtype=np.int64) * 100_000_000
    lat = np.radians(48.1 + rng.normal(0, 1e-3, e))
    lon = np.radians(11.5 + rng.normal(0, 1e-3, e))
    h = 500 + rng.normal(0, 1, e)
    v = rng.normal(0, 30, (e, 3))
    t_nmea = _median_s(lambda: nmea_sentences(tg, lat, lon, h, v, which=SENTENCES), runs)
    # the render target: one hour at 10 Hz, all five sentences (also with --quick: it is short)
    eh = 36_000
    th = t0 + np.arange(eh, dtype=np.int64) * 100_000_000
    lat_h, lon_h = np.resize(lat, eh), np.resize(lon, eh)
    h_h, v_h = np.resize(h, eh), np.resize(v, (eh, 3))
    t_nmea_1h = _median_s(lambda: nmea_sentences(th, lat_h, lon_h, h_h, v_h, which=SENTENCES), runs)
    c_nmea_1h = _median_s(
        lambda: nmea_sentences(th, lat_h, lon_h, h_h, v_h, which=SENTENCES), runs, time.process_time
    )
    er = 3600  # the old per-sentence formatter on six minutes (~0.25 s a run)
    t_nmea_ref = _median_s(
        lambda: _nmea_sentences_reference(tg[:er], lat[:er], lon[:er], h[:er], v[:er], which=SENTENCES), 3
    )
    t_ubx = _median_s(lambda: ubx_nav_pvt(tg, lat, lon, h, v), runs)

    return {
        "data_duration_s": seconds,
        "runs_count": runs,
        "serial_frames_count": n,
        "serial_bytes": len(buf),
        "serial_encode_s": round(t_enc, 4),
        "serial_encode_frames_per_s": round(n / t_enc),
        "serial_encode_x_realtime": round(seconds / t_enc, 1),
        "serial_decode_s": round(t_dec, 4),
        "serial_decode_frames_per_s": round(n / t_dec),
        "serial_stream_decode_4k_frames_per_s": round(n / t_stream),
        "serial_stream_decode_4k_MB_per_s": round(len(buf) / t_stream / 1e6, 2),
        "can_frames_count": len(cf),
        "can_encode_frames_per_s": round(len(cf) / t_can_enc),
        "can_decode_frames_per_s": round(len(cf) / t_can_dec),
        "nmea_us_per_sentence": round(t_nmea / (5 * e) * 1e6, 3),
        "nmea_fast_1h_10hz_5_sentences_s": round(t_nmea_1h, 4),
        "nmea_fast_1h_10hz_5_sentences_cpu_s": round(c_nmea_1h, 4),
        "nmea_reference_us_per_sentence": round(t_nmea_ref / (5 * er) * 1e6, 2),
        "nmea_fast_speedup_x": round(t_nmea_ref / (5 * er) / (t_nmea / (5 * e)), 1),
        "ubx_nav_pvt_us_per_frame": round(t_ubx / e * 1e6, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.daq", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="six minutes of data instead of one hour")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--runs", type=int, default=None, help="timed runs per figure (median)")
    a = ap.parse_args()
    res = run(a.quick, a.runs)
    from bench.daq_ingest import ingest_bench  # end-to-end logger ingest: pty serial + slcan CAN

    res.update(ingest_bench(a.quick))
    emit(res, a.json, 40)


if __name__ == "__main__":
    main()
