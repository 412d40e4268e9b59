"""Rendering scenes into recordings: ideal closure through the free INS, determinism, chunking,
named-stream independence, what a recording holds, and bad input through the CLI."""

from __future__ import annotations

import ast
import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from daq.hg1700 import decode_buffer
from daq.recording import RecordingReader
from hilnav.cli import main
from nav.earth import WGS84
from nav.exceptions import HilnavError
from nav.frames import attitude_error, quat_to_dcm
from nav.geoid import undulation_m
from nav.strapdown import InsState, run_free_ins
from sim.render import render_scene
from sim.scene import Scene, load_scene, merge_edit
from sim.vehicles.source import MARGIN_STEPS as MARGIN
from sim.vehicles.source import vehicle_source, vehicle_trajectory


def variant(name: str, edit: dict[str, Any] | None = None, **scene: Any) -> Scene:
    """A built-in scene with nested keys replaced (``None`` removes a section)."""
    data = copy.deepcopy(load_scene(name).scene.model_dump(exclude_none=True))
    merge_edit(data, {**(edit or {}), "scene": {**data["scene"], **scene}})
    return Scene.model_validate(data)


def wire(path: Path) -> dict[str, tuple[bytes, np.ndarray]]:
    """Every wire source's bytes and per-frame times (CAN: the packed frame arrays)."""
    r = RecordingReader(path)
    out: dict[str, tuple[bytes, np.ndarray]] = {}
    for name, info in r.sources.items():
        if info.kind == "can":
            c = r.read_can(name)
            out[name] = (c["data"].tobytes() + c["arb_id"].tobytes(), c["t_ns"])
        else:
            data, _, t = r.read_bytes(name)
            out[name] = (data, t)
    return out


def assert_same_render(a: Path, b: Path) -> dict[str, tuple[bytes, np.ndarray]]:
    """Two recordings hold the same wire bytes, frame times and truth channels → a's :func:`wire`."""
    wa, wb = wire(a), wire(b)
    for src in wa:
        assert wa[src][0] == wb[src][0] and np.array_equal(wa[src][1], wb[src][1]), src
    ra, rb = RecordingReader(a), RecordingReader(b)
    for ch in ("trajectory", "vehicle", "ideal_imu", "imu_errors", "gnss"):
        ta, tb = ra.read_truth(ch), rb.read_truth(ch)
        for k in ta:
            assert np.array_equal(ta[k], tb[k]), (ch, k)
    return wa


# ------------------------------------------------------------------ ideal closure (method S1)
@pytest.fixture(scope="module")
def ideal_pattern(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The full built-in Cessna pattern with ideal sensors (no error model), IMU serial only."""
    sc = variant(
        "cessna-pattern",
        {
            "sensors": {"imu": {"error_model": None}, "gnss": None},
            "outputs": {"nmea": None, "ubx": None},
        },
    )
    out = tmp_path_factory.mktemp("closure") / "pattern.mcap"
    render_scene(sc, out)
    return out


def _closure(rec: RecordingReader, dtheta: np.ndarray, dv: np.ndarray) -> tuple[float, float]:
    tr = rec.read_truth("trajectory")  # 100 Hz = the IMU frame boundaries
    c_true = quat_to_dcm(tr["q_bl"])
    init = InsState(tr["lat_rad"][0], tr["lon_rad"][0], tr["h_m"][0], tr["vel_enu_mps"][0], c_true[0])
    sol = run_free_ins(dtheta, dv, init, dt_ns=10_000_000)
    assert len(sol.lat) == len(tr["t_ns"])
    dvel = np.abs(sol.v_enu - tr["vel_enu_mps"]).max()
    datt = np.linalg.norm(attitude_error(sol.c_bl, c_true), axis=-1).max()
    return float(dvel), float(datt)


def test_ideal_closure_of_the_cessna_pattern_from_the_decoded_wire_bytes(ideal_pattern: Path) -> None:
    rec = RecordingReader(ideal_pattern)
    tr = rec.read_truth("trajectory")
    assert tr["h_m"].max() - tr["h_m"][0] > 250  # it really flew the pattern …
    assert np.linalg.norm(tr["vel_enu_mps"][-1]) < 0.05  # … and landed and stopped
    veh = rec.read_truth("vehicle")
    assert np.array_equal(veh["t_ns"], tr["t_ns"][::10])  # 10 Hz
    assert veh["on_ground"][0] == 1 and veh["on_ground"].min() == 0 and veh["on_ground"][-1] == 1
    assert 55 * 0.514 < veh["ias_mps"].max() < 130 * 0.514
    data, _, t = rec.read_bytes("imu")
    frames, stats = decode_buffer(data, "hg1700-ag58")
    assert stats.checksum_errors == 0 and stats.resyncs == 0 and stats.counter_gaps == 0
    assert len(frames) == len(t) == 600 * 1200
    ine = frames.is_inertial
    dvel, datt = _closure(rec, frames.dtheta_rad[ine], frames.dv_mps[ine])
    assert dvel < 0.01, dvel
    assert datt < 1e-5, datt


def test_ideal_closure_of_the_cessna_pattern_on_unquantised_increments(ideal_pattern: Path) -> None:
    rec = RecordingReader(ideal_pattern)
    ideal = rec.read_truth("ideal_imu")
    dvel, datt = _closure(rec, ideal["dtheta_rad"], ideal["dv_mps"])
    assert dvel < 0.01, dvel
    assert datt < 1e-5, datt
    # the wire's quantised increments (with carry) sum to the ideal ones within one LSB
    data, _, _ = rec.read_bytes("imu")
    frames, _ = decode_buffer(data)
    q = frames.dtheta_rad[frames.is_inertial]
    assert np.abs(np.cumsum(q - ideal["dtheta_rad"], axis=0)).max() <= 2.0**-33


def test_ideal_closure_of_the_cessna_pattern_at_400_hz(tmp_path: Path) -> None:
    """At 400 Hz the 100 Hz control steps (and the gear's force jumps) made dV/dt jump inside
    the Δv stencils: 12.5 mm/s before Δv was taken by parts (review issue 4 #2), 9.5 mm/s after;
    0.32 mm/s and 1.3e-7 rad since the wind steps with the controls, the gear damper fades in
    and Δθ uses the broken stencils too (docs/scenes.md) — bounded at 2 mm/s, 1e-6 rad here."""
    sc = variant(
        "cessna-pattern",
        {
            "integration": {"rate_hz": 400},
            "sensors": {"imu": {"error_model": None}, "gnss": None},
            "outputs": {"nmea": None, "ubx": None, "imu_serial": None},
        },
    )
    render_scene(sc, tmp_path / "p400.mcap")
    rec = RecordingReader(tmp_path / "p400.mcap")
    ideal = rec.read_truth("ideal_imu")
    dvel, datt = _closure(rec, ideal["dtheta_rad"], ideal["dv_mps"])
    assert dvel < 2e-3, dvel
    assert datt < 1e-6, datt


def test_ideal_closure_of_the_cross_country_at_its_own_200_hz(tmp_path: Path) -> None:
    """The 75-min cross-country at its scene rate (200 Hz): the issue's closure bounds hold over
    the whole flight. Measured 6.5 mm/s and 4.1e-6 rad, nearly all from touchdown (≤ 0.3 mm/s
    before it: the gear's contact kink inside the 5 ms stencils); 400 Hz: 1.45 mm/s, 8.6e-7 rad."""
    sc = variant(
        "cessna-cross-country",
        {
            "sensors": {"imu": {"error_model": None}, "gnss": None},
            "outputs": {"nmea": None, "ubx": None, "imu_serial": None},
        },
    )
    assert sc.integration.rate_hz == 200
    render_scene(sc, tmp_path / "xc.mcap")
    rec = RecordingReader(tmp_path / "xc.mcap")
    ideal = rec.read_truth("ideal_imu")
    assert len(ideal["dtheta_rad"]) == 450_000
    dvel, datt = _closure(rec, ideal["dtheta_rad"], ideal["dv_mps"])
    assert dvel < 0.01, dvel
    assert datt < 1e-5, datt


# ------------------------------------------------------------------ determinism and chunking
SHORT = {"outputs": {"imu_can": {"dbc": "hg1700", "control": True}}}


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path: Path) -> None:
    sc = variant("cessna-pattern", SHORT, duration_s=30.0)
    render_scene(sc, tmp_path / "a.mcap")
    render_scene(sc, tmp_path / "b.mcap")
    render_scene(sc, tmp_path / "c.mcap", seed=sc.scene.seed + 1)
    a, b, c = wire(tmp_path / "a.mcap"), wire(tmp_path / "b.mcap"), wire(tmp_path / "c.mcap")
    assert set(a) == {"imu", "imu_can", "gnss", "gnss_ubx"}
    for src in a:
        assert a[src][0] == b[src][0] and np.array_equal(a[src][1], b[src][1]), src
        assert a[src][0] != c[src][0], src  # IMU noise, GNSS noise and the wind all change


@pytest.mark.parametrize("chunk_s", [1.7, 10.0])  # 13 chunks of 1.7 s; 10 s: whole blocks, cut per chunk
def test_bytes_do_not_depend_on_the_chunk_length(tmp_path: Path, chunk_s: float) -> None:
    sc = variant("cessna-pattern", SHORT, duration_s=21.0)
    render_scene(sc, tmp_path / "big.mcap", chunk_s=60.0)
    render_scene(sc, tmp_path / "small.mcap", chunk_s=chunk_s)
    assert_same_render(tmp_path / "big.mcap", tmp_path / "small.mcap")


@pytest.mark.parametrize("rate_hz", [100, 200])
def test_bytes_do_not_depend_on_the_chunk_length_at_low_internal_rates(tmp_path: Path, rate_hz: int) -> None:
    """At 100/200 Hz a control segment has 2/3 samples and the accelerometer samples come by parts
    from the whole segment: chunks cut anywhere (0.03 s is 3–6 samples) still give the same bytes."""
    sc = variant("cessna-cross-country", {**SHORT, "integration": {"rate_hz": rate_hz}}, duration_s=12.0)
    render_scene(sc, tmp_path / "big.mcap", chunk_s=60.0)
    render_scene(sc, tmp_path / "small.mcap", chunk_s=0.03)
    assert_same_render(tmp_path / "big.mcap", tmp_path / "small.mcap")


def test_toggling_wind_leaves_the_gnss_and_imu_noise_realisations_unchanged(tmp_path: Path) -> None:
    with_wind = variant("cessna-pattern", duration_s=40.0)
    calm = variant("cessna-pattern", {"environment": {"wind": None}}, duration_s=40.0)
    render_scene(with_wind, tmp_path / "wind.mcap")
    render_scene(calm, tmp_path / "calm.mcap")
    rw, rc = RecordingReader(tmp_path / "wind.mcap"), RecordingReader(tmp_path / "calm.mcap")
    gw, gc = rw.read_truth("gnss"), rc.read_truth("gnss")
    assert not np.array_equal(gw["vel_enu_mps"], gc["vel_enu_mps"])  # the wind did move the aircraft
    assert np.array_equal(gw["vel_noise_enu_mps"], gc["vel_noise_enu_mps"])
    # the position noise is σ·DOP(t)/DOP_ref times the same realisation; the DOPs follow where the
    # aircraft is (the wind moved it by metres): the realisation, noise/σ(t), is the same
    np.testing.assert_allclose(gw["pos_noise_enu_m"] / gw["pos_sigma_enu_m"],
                               gc["pos_noise_enu_m"] / gc["pos_sigma_enu_m"], rtol=1e-12, atol=0)
    assert not np.array_equal(gw["pos_sigma_enu_m"], gc["pos_sigma_enu_m"])
    ew, ec = rw.read_truth("imu_errors"), rc.read_truth("imu_errors")
    assert np.array_equal(ew["gyro_bias_radps"], ec["gyro_bias_radps"])
    assert np.array_equal(ew["accel_bias_mps2"], ec["accel_bias_mps2"])


# ------------------------------------------------------------------ what a recording holds
def test_recording_contents_static_scene(tmp_path: Path) -> None:
    out = tmp_path / "static.mcap"
    summary = render_scene("static", out, duration_s=12.0, seed=9)
    assert summary.frames == {"imu": 600 * 12, "gnss": 2 * 12}  # GGA + RMC at 1 Hz, after the 0.1 s delay
    rec = RecordingReader(out)
    meta = rec.metadata["recording"]
    assert meta["seed"] == "9" and meta["scene"] == "static" and meta["software_version"]
    assert rec.sources["imu"].kind == "imu-serial" and rec.sources["imu"].settings["profile"] == "hg1700-ag58"
    assert rec.sources["gnss"].kind == "gnss-nmea"
    att = rec.attachments()
    assert att["scene/static.toml"] == load_scene("static").text.encode()
    assert b'name = "hg1700-ag58"' in att["error-model/hg1700-ag58.toml"]
    # --seed/--duration changed the scene: the effective one is attached too, and reproduces it
    eff = tmp_path / "static.toml"  # the same name as the original: the attachments must not collide
    eff.write_bytes(att["scene-effective/static.toml"])
    again = load_scene(eff).scene.scene
    assert (again.seed, again.duration_s) == (9, 12.0)
    render_scene(eff, tmp_path / "again.mcap")  # no overrides this time: nothing extra attached
    again_rec = RecordingReader(tmp_path / "again.mcap")
    assert again_rec.read_bytes("imu")[0] == rec.read_bytes("imu")[0]
    assert set(again_rec.attachments()) == {"scene/static.toml", "error-model/hg1700-ag58.toml"}
    assert again_rec.attachments()["scene/static.toml"] == att["scene-effective/static.toml"]
    data, _, t = rec.read_bytes("imu")
    assert np.all(np.diff(t) > 0) and t.dtype == np.int64
    assert t[5] == 10_000_000 and t[-1] == 12 * 10**9  # inertial message at each frame end
    # a static IMU: the ideal gyros read exactly Earth rate, the accelerometers g; the wire
    # carries ideal + the realised errors (quantised with carry: within one LSB of the sums)
    ideal, err = rec.read_truth("ideal_imu"), rec.read_truth("imu_errors")
    w = ideal["dtheta_rad"] / 0.01
    u = 7.292115e-5
    assert np.allclose(np.hypot(w[:, 0], w[:, 1]), u * np.cos(np.radians(55.0)), rtol=0, atol=1e-12)
    assert np.allclose(w[:, 2], u * np.sin(np.radians(55.0)), rtol=0, atol=1e-12)
    # the scene's Earth: WGS-84 normal gravity at 180 m MSL = 180 m + N(EGM96) above the ellipsoid
    g = float(WGS84.gravity(np.radians(55.0), 180.0 + undulation_m(np.radians(55.0), np.radians(37.0))))
    assert np.allclose(ideal["dv_mps"] / 0.01, [0.0, 0.0, g], rtol=0, atol=1e-9)
    frames, _ = decode_buffer(data)
    ine = frames.is_inertial
    d_err = np.cumsum(frames.dtheta_rad[ine] - ideal["dtheta_rad"] - err["gyro_dtheta_error_rad"], axis=0)
    v_err = np.cumsum(frames.dv_mps[ine] - ideal["dv_mps"] - err["accel_dv_error_mps"], axis=0)
    assert np.abs(d_err).max() <= 0.5 * 2.0**-33 * 1.001
    assert np.abs(v_err).max() <= 0.5 * 2.0**-27 * 0.3048 * 1.001
    assert np.abs(err["gyro_bias_radps"]).max() > 0  # the error model was applied
    # NMEA parses back to the truth position within the noise
    gn = rec.read_truth("gnss")
    gdata, goff, gt = rec.read_bytes("gnss")
    from pynmeagps import NMEAReader

    first = NMEAReader.parse(gdata[goff[0] : goff[1]])
    assert first.msgID == "GGA"
    assert abs(first.lat - np.degrees(gn["lat_rad"][0])) < 1e-4  # ≈ 11 m, σ 1.5 m
    assert gt[0] >= 100_000_000  # not before the 0.1 s receiver delay


def test_only_what_the_scene_names_is_computed(tmp_path: Path) -> None:
    sc = variant("static", {"sensors": {"gnss": None}, "outputs": {"nmea": None, "truth": {"errors": False}}})
    summary = render_scene(sc, tmp_path / "imu_only.mcap", duration_s=5.0)
    assert "ideal_gnss" not in summary.stage_s and "gnss_errors" not in summary.stage_s
    rec = RecordingReader(tmp_path / "imu_only.mcap")
    assert set(rec.sources) == {"imu"}
    with pytest.raises(Exception, match="gnss"):
        rec.read_truth("gnss")


def test_error_stages_run_only_for_a_consumer(tmp_path: Path) -> None:
    """Review issue 4 #3: sensors with error models feeding only the ideal truth channels run
    the ideal stages but not imu_errors / gnss_errors (nothing would use their output)."""
    sc = variant("static", {"outputs": {"imu_serial": None, "nmea": None, "truth": {"errors": False}}})
    assert sc.sensors.imu.error_model and sc.sensors.gnss.error_model  # type: ignore[union-attr]
    summary = render_scene(sc, tmp_path / "truth_only.mcap", duration_s=3.0)
    assert {"ideal_imu", "ideal_gnss", "truth"} <= set(summary.stage_cpu_s), summary.stage_cpu_s
    assert not {"imu_errors", "gnss_errors"} & set(summary.stage_cpu_s), summary.stage_cpu_s
    rec = RecordingReader(tmp_path / "truth_only.mcap")
    assert set(rec.sources) == set()
    assert len(rec.read_truth("ideal_imu")["t_ns"]) == 300 and len(rec.read_truth("gnss")["t_ns"]) == 3
    with_errors = variant("static", {"outputs": {"imu_serial": None, "nmea": None}})
    summary = render_scene(with_errors, tmp_path / "errors.mcap", duration_s=3.0)
    assert {"imu_errors", "gnss_errors"} <= set(summary.stage_cpu_s)


def test_log_view_plots_the_vehicle_channel(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`hilnav log view` of a Cessna render: /decoded/truth_vehicle with IAS, α, β and the
    controls as JSON scalars (Foxglove Plot panels), strict JSON, equal to the truth values."""
    import json

    from mcap.reader import make_reader

    out = tmp_path / "flight.mcap"
    no_gnss = {"sensors": {"gnss": None}, "outputs": {"nmea": None, "ubx": None}}
    render_scene(variant("cessna-pattern", no_gnss, duration_s=20.0), out)
    assert main(["log", "view", str(out), "--rate", "5"]) == 0
    assert "/decoded/truth_vehicle" in capsys.readouterr().out
    view = tmp_path / "flight.view.mcap"
    veh = RecordingReader(out).read_truth("vehicle")
    t, msgs = RecordingReader(view).read_decoded("truth_vehicle")
    assert np.array_equal(t, veh["t_ns"][::2])  # 10 Hz decimated to 5 Hz
    for key in ("ias_mps", "alpha_rad", "beta_rad", "throttle", "elevator_rad", "aileron_rad", "rudder_rad"):
        assert np.allclose([m[key] for m in msgs], veh[key][::2], rtol=0, atol=1e-12), key
    assert max(m["ias_mps"] for m in msgs) > 10.0  # the take-off roll accelerates
    with view.open("rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages(topics=["/decoded/truth_vehicle"]):
            assert schema.encoding == "jsonschema"
            assert "ias_mps" in json.loads(schema.data)["properties"]
            json.loads(message.data, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))


def test_car_loop_renders_can_and_serial(tmp_path: Path) -> None:
    out = tmp_path / "car.mcap"
    s = render_scene("car-loop", out, duration_s=20.0)
    assert s.frames["imu"] == 600 * 20 and s.frames["imu_can"] == 4 * 100 * 20
    can = RecordingReader(out).read_can("imu_can")
    assert np.all(np.diff(can["t_ns"]) >= 0)
    assert set(np.unique(can["arb_id"]).tolist()) == {291, 292, 293, 294}


# ------------------------------------------------------------------ bad input through the CLI
def test_render_bad_scene_one_line_exit_2_and_no_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    text = Path(load_scene("static").origin).read_text()
    bad.write_text(text.replace("[outputs.nmea]", "[outputs.nmae]"))
    out = tmp_path / "x.mcap"
    assert main(["sim", "render", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown key 'outputs.nmae'" in err
    assert "allowed keys: compression, imu_serial" in err
    assert not out.exists() and not list(tmp_path.glob("*.part"))
    assert main(["sim", "render", "static", "-o", str(tmp_path / "no" / "x.mcap")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["sim", "render", "static", "-o", str(out), "--duration", "-3"]) == 2
    assert "scene.duration_s" in capsys.readouterr().err


def test_render_cli_writes_the_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s.mcap"
    assert main(["sim", "render", "static", "-o", str(out), "--duration", "3", "--seed", "4"]) == 0
    cap = capsys.readouterr()
    assert "rendered static (3 s, seed 4)" in cap.out and "imu 1800 frames" in cap.out
    assert cap.err == ""  # no progress bar when stderr is not a terminal
    assert RecordingReader(out).metadata["recording"]["seed"] == "4"


def test_imu_mounting_rotates_the_ideal_outputs(tmp_path: Path) -> None:
    """IMU yawed 90° in the body (mount heading 90°): its axes see the body's rates rotated."""
    ideal = {"error_model": None}
    plain = variant("static", {"sensors": {"imu": ideal, "gnss": None}, "outputs": {"nmea": None}})
    yawed = {**ideal, "mount_deg": [90.0, 0.0, 0.0]}
    mounted = variant("static", {"sensors": {"imu": yawed, "gnss": None}, "outputs": {"nmea": None}})
    render_scene(plain, tmp_path / "p.mcap", duration_s=1.0)
    render_scene(mounted, tmp_path / "m.mcap", duration_s=1.0)
    a = RecordingReader(tmp_path / "p.mcap").read_truth("ideal_imu")["dtheta_rad"]
    b = RecordingReader(tmp_path / "m.mcap").read_truth("ideal_imu")["dtheta_rad"]
    assert abs(a[0, 1]) > 1e-7 and abs(a[0, 0]) < 1e-15  # heading 0: Earth rate on body Y (north)
    # the IMU's forward axis points to the body's right wing: body Y shows up on the IMU's −X
    assert np.allclose(b[:, 0], -a[:, 1], rtol=0, atol=1e-15)
    assert np.allclose(b[:, 1], a[:, 0], rtol=0, atol=1e-15)
    assert np.allclose(b[:, 2], a[:, 2], rtol=0, atol=1e-15)


# ------------------------------------------------------------------ chunked stages (bounded memory)
SHORT_ROUTE = [
    {"segment": "static", "duration_s": 2.0},
    {"segment": "straight", "speed_mps": 10.0, "duration_s": 3.0},
    {"segment": "turn", "angle_deg": 45.0, "yaw_rate_dps": 15.0, "speed_mps": 10.0},
    {"segment": "stop", "duration_s": 1.0},
]


def test_a_route_shorter_than_the_scene_is_held_at_rest_whatever_the_chunks(tmp_path: Path) -> None:
    sc = variant("car-loop", {"route": SHORT_ROUTE}, duration_s=40.0)
    render_scene(sc, tmp_path / "big.mcap", chunk_s=60.0)
    render_scene(sc, tmp_path / "small.mcap", chunk_s=0.3)  # the route ends inside a chunk
    big = assert_same_render(tmp_path / "big.mcap", tmp_path / "small.mcap")
    assert set(big) == {"imu", "imu_can", "gnss"}
    tr = RecordingReader(tmp_path / "big.mcap").read_truth("trajectory")
    rest = tr["t_ns"] >= 32 * 10**9  # the route (31.94 s) is over: standing still at its end
    assert rest.sum() == 801 and np.all(tr["vel_enu_mps"][rest] == 0.0)
    assert np.all(tr["pos_enu_m"][rest] == tr["pos_enu_m"][rest][0])
    assert np.linalg.norm(tr["pos_enu_m"][rest][0]) > 25.0  # it did drive first


def test_a_route_that_ends_moving_cannot_be_held(tmp_path: Path) -> None:
    moving = [{"segment": "static", "duration_s": 1.0},
              {"segment": "straight", "speed_mps": 5.0, "duration_s": 2.0}]
    sc = variant("car-loop", {"route": moving}, duration_s=10.0)
    with pytest.raises(HilnavError, match=r"car route lasts 8\.2 s, shorter than scene\.duration_s 10 s, "
                                          "and does not end at rest; end the route with a 'stop' segment"):
        render_scene(sc, tmp_path / "x.mcap", chunk_s=1.0)
    assert not list(tmp_path.iterdir())  # neither the recording nor its .part


def test_vehicle_pieces_equal_the_whole_flight() -> None:
    """The flight, flown in pieces of any size by the render's buffer, is the one long flight."""
    sc = variant("cessna-pattern", duration_s=20.0)
    whole = vehicle_trajectory(sc)
    src = vehicle_source(sc)
    sizes = [1, 7, 400, 3333, 2, 10**6]
    parts = [src.take(n) for n in sizes]
    assert sum(len(p) for p in parts) == len(whole) == src.n_total
    for k in ("pos_enu_m", "vel_enu_mps", "acc_enu_mps2", "c_bl", "omega_bl_b"):
        assert np.array_equal(np.concatenate([getattr(p, k) for p in parts]), getattr(whole, k)), k
    for k in whole.extra:
        assert np.array_equal(np.concatenate([p.extra[k] for p in parts]), whole.extra[k]), k
    assert [p.t0_ns for p in parts[:3]] == [0, sc.dt_ns, 8 * sc.dt_ns]
    assert len(src.take(5)) == 0  # all handed out


def test_the_trajectory_buffer_keeps_only_the_current_chunk() -> None:
    from sim.render import TrajectoryBuffer, _earth, _Timer

    sc = variant("car-loop", duration_s=600.0)
    buf = TrajectoryBuffer(vehicle_source(sc), _earth(sc))
    timer = _Timer({}, {})
    chunk = 10 * 10**9
    sizes = []
    for t in range(0, 600 * 10**9, chunk):
        buf.need(max(0, t - 100_000_000), t + chunk, timer)
        win = buf.window(t, t + chunk)
        assert win.off_ns <= t and win.off_ns + (len(win.traj) - 1) * win.traj.dt_ns >= t + chunk
        sizes.append(buf.hi - buf.lo)
    per_chunk = chunk // sc.dt_ns
    assert max(sizes) <= per_chunk + 100_000_000 // sc.dt_ns + 3 * MARGIN
    assert buf.hi == 600 * 10**9 // sc.dt_ns + MARGIN // 2 + 1  # the whole scene went through it


def test_random_error_constants_are_metadata_once_not_per_frame_truth(tmp_path: Path) -> None:
    sc = variant("static", {"sensors": {"imu": {"error_model": "hg1700-ag58-aircraft"}}}, duration_s=4.0)
    render_scene(sc, tmp_path / "a.mcap", chunk_s=1.0)
    rec = RecordingReader(tmp_path / "a.mcap")
    consts = rec.metadata["imu_error_constants"]
    assert set(consts) == {"gyro_matrix", "accel_matrix", "gyro_g_sensitivity_radps_per_mps2"}
    m = np.array(ast.literal_eval(consts["gyro_matrix"]))  # repr of a nested list of floats
    assert m.shape == (3, 3) and 0.99 < m[0, 0] < 1.01 and m[0, 1] != 0.0
    err = rec.read_truth("imu_errors")
    assert not any("matrix" in k for k in err) and len(err["t_ns"]) == 400


def test_control_times_of_a_chunk_equal_control_times_ns_whatever_the_chunk_lengths() -> None:
    """The pipeline shifts one per-length pattern of the 600 Hz sample times by whole frames."""
    from sim.render import Chunk, TrajectoryBuffer, _earth, _Pipeline, _Timer, control_times_ns

    sc = variant("cessna-cross-country", duration_s=5.0)
    e = _earth(sc)
    pipe = _Pipeline(sc, TrajectoryBuffer(vehicle_source(sc), e), e, _Timer({}, {}))
    for f0, f1 in ((0, 7), (7, 9), (9, 9 + 12345), (12354, 12355), (10**7, 10**7 + 3)):
        got = pipe.control_times(Chunk(0, f0, f1, False))
        assert got.dtype == np.int64 and np.array_equal(got, control_times_ns(f0, f1)), (f0, f1)


def test_the_buffer_reads_vehicle_extras_across_its_pieces() -> None:
    """The buffer keeps the flight's extra arrays in the pieces the source handed out (no copy per
    chunk); extra_at gathers them across pieces exactly as from the whole flight."""
    from sim.render import TrajectoryBuffer, _earth, _Timer

    sc = variant("cessna-pattern", {"environment": {"wind": None}}, duration_s=6.0)
    whole = vehicle_trajectory(sc)
    buf = TrajectoryBuffer(vehicle_source(sc), _earth(sc))
    step = 1_000_000_000
    for t in range(0, 6 * step, step):
        buf.need(t, t + step, _Timer({}, {}))
        k = np.arange(max(buf.lo, (t - 50_000_000) // sc.dt_ns), buf.hi, 7)
        got = buf.extra_at(k)
        assert buf.has_extra and set(got) == set(whole.extra) and len(buf.extras) <= 3
        for name, a in got.items():
            assert a.dtype == whole.extra[name].dtype and np.array_equal(a, whole.extra[name][k]), name
