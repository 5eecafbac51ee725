"""Processor in the loop: the Cortex-M4F image (make pil) on QEMU's mps2-an386 runs the tick
against firmware_py, every output identical on every tick (floats bit for bit).

`make test` (profile "ci") replays one golden vector file and one curated back-to-back
scenario on the target, checks the FPSCR the startup code leaves, the law over awkward floats,
and that an image built with one perturbed constant is caught with its first difference named;
`make c-check` (EHA_B2B_PROFILE=c-check) replays every vector file and a back-to-back stream
of >= 1e5 ticks, and records the counts, the instructions and the stack per tick."""

from __future__ import annotations

import random
import re
import struct
from array import array
from pathlib import Path

import b2b_inputs
import pytest
from b2b_inputs import PROFILE
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py import constants as C
from firmware_py.controller import Controller
from firmware_py.hal import ADC_CHANNEL_NAMES
from hil.controller import pil
from tools.firmware.export import HEADER_NAME, VECTOR_COLUMNS, read_vectors, render_header

REPO = Path(__file__).resolve().parents[2]
VECTORS = REPO / "tests" / "firmware" / "golden" / "vectors"
ALL_VECTORS = sorted(p.stem for p in VECTORS.glob("*.csv"))
CI_VECTORS = ["c_road_20ms_lqg"]
FIELDS = ("digipot_code", "gate_a", "gate_b", "fault", "em_state", "adc_clipped", "drive_mode", "mode_rejects",
          "speed_bin", "force_cmd_n", "estimate")
_f32 = struct.Struct("<f")
COL = {name: i for i, name in enumerate(VECTOR_COLUMNS)}   # a vector row's columns by name
STATS = b2b_inputs.STATS        # what make c-check reads (tests/firmware_c/conftest.py)
STATS.update({"pil_vectors_files": 0, "pil_vectors_ticks": 0, "pil_vectors_mismatched_ticks": 0,
              "pil_back_to_back_examples": 0, "pil_back_to_back_ticks": 0, "pil_back_to_back_mismatched_ticks": 0,
              "pil_first_difference": None, "pil_instructions": [], "pil_stack_bytes_max": 0})
B2B_TICKS_MIN = 100000 if PROFILE == "c-check" else 0


@pytest.fixture(scope="module")
def target(pil_image):
    t = pil.PilTarget(pil_image)
    yield t
    t.close()


def _values(ctl) -> dict:
    return {"digipot_code": ctl.digipot_code, "gate_a": int(bool(ctl.gate_a)), "gate_b": int(bool(ctl.gate_b)),
            "fault": ctl.fault, "em_state": ctl.em_state, "adc_clipped": ctl.adc_clipped,
            "drive_mode": ctl.drive_mode, "mode_rejects": ctl.mode_rejects, "speed_bin": ctl.speed_bin,
            "force_cmd_n": ctl.force_cmd_n, "estimate": list(ctl.estimate)}


def _bits(v):
    return [_f32.pack(x) for x in v] if isinstance(v, list) else (_f32.pack(v) if isinstance(v, float) else v)


def first_field_difference(want: dict, got: dict) -> str | None:
    """The first output that differs, with both values (floats with their float32 bits)."""
    for name in FIELDS:
        if name not in want:
            continue
        w, g = want[name], got[name]
        if _bits(w) != _bits(g):
            if isinstance(w, list):
                i = next(i for i in range(len(w)) if _bits(w[i]) != _bits(g[i]))
                return (f"{name}[{i}]: firmware_py {w[i]!r} (0x{_f32.pack(w[i])[::-1].hex()}), "
                        f"target {g[i]!r} (0x{_f32.pack(g[i])[::-1].hex()})")
            if isinstance(w, float):
                return (f"{name}: firmware_py {w!r} (0x{_f32.pack(w)[::-1].hex()}), "
                        f"target {g!r} (0x{_f32.pack(g)[::-1].hex()})")
            return f"{name}: firmware_py {w!r}, target {g!r}"
    return None


def replay_vectors(target, name: str, *, stop_at_first: bool = False) -> tuple[int, int, str | None, list[int]]:
    """A vector file through the target: (ticks, mismatched ticks, first difference, instructions)."""
    meta, rows = read_vectors(VECTORS / f"{name}.csv")
    ctl = pil.PilController(policy=int(meta["policy"]), target=target)
    ctl.measure_stack(True)
    bad = []
    first = []
    instructions = []
    stack = []

    def on_tick(k, c):
        row = rows[k]
        want = {f: row[COL[f]] for f in FIELDS if f in COL}
        want["estimate"] = [row[COL[f"x{i}"]] for i in range(5)]
        got = _values(c)
        instructions.append(c.last_instructions)
        stack.append(c.last_stack_bytes)
        diff = first_field_difference(want, got)
        if diff is not None:
            bad.append(k)
            if not first:
                first.append(f"{name}: tick {row[0]}: {diff}")
            if stop_at_first:
                raise _Stop

    try:
        ctl.run(((r[COL["adc_status"]], [r[COL[f"adc_{n}"]] for n in ADC_CHANNEL_NAMES], r[COL["speed_status"]],
                  r[COL["speed_raw"]], r[COL["mode_status"]], r[COL["mode_raw"]], False) for r in rows), on_tick)
    except _Stop:
        target.close()          # requests were left in flight: this target is done
    else:
        ctl.measure_stack(False)
        STATS["pil_stack_bytes_max"] = max(STATS["pil_stack_bytes_max"], max(stack))
    return len(rows), len(bad), (first[0] if first else None), instructions


class _Stop(Exception):
    pass


@pytest.mark.parametrize("name", ALL_VECTORS if PROFILE == "c-check" else CI_VECTORS)
def test_golden_vectors_replay_bit_for_bit_on_the_target(target, name):
    ticks, bad, first, instructions = replay_vectors(target, name)
    STATS["pil_vectors_files"] += 1
    STATS["pil_vectors_ticks"] += ticks
    STATS["pil_vectors_mismatched_ticks"] += bad
    STATS["pil_instructions"].extend(instructions)
    if first and STATS["pil_first_difference"] is None:
        STATS["pil_first_difference"] = first
    assert ticks > 0
    assert bad == 0, f"{bad} of {ticks} ticks differ; first {first}"
    # the tick runs thousands of instructions of software double on the target, and the stack
    # it dirties is more than the call's own return address
    assert min(instructions) > 1000 and STATS["pil_stack_bytes_max"] > 8


def run_back_to_back(target, sc) -> tuple[int, int, str | None]:
    """One scenario through firmware_py and the target: (ticks, mismatched ticks, first difference)."""
    ticks = b2b_inputs.inputs(sc)
    py = Controller(policy=sc.policy)
    want = []
    for adc_status, counts, speed_status, speed_raw, mode_status, mode_raw, reset in ticks:
        if reset:
            py.reset()
        py.step(adc_status, array("H", counts), speed_status, speed_raw, mode_status, mode_raw)
        want.append(_values(py))
    ctl = pil.PilController(policy=sc.policy, target=target)
    bad = []
    first = []

    def on_tick(k, c):
        diff = first_field_difference(want[k], _values(c))
        if diff is not None:
            bad.append(k)
            if not first:
                first.append(f"tick {k}: inputs {ticks[k]}: {diff}")

    ctl.run(ticks, on_tick)
    STATS["pil_back_to_back_examples"] += 1
    STATS["pil_back_to_back_ticks"] += len(ticks)
    STATS["pil_back_to_back_mismatched_ticks"] += len(bad)
    if first and STATS["pil_first_difference"] is None:
        STATS["pil_first_difference"] = first[0]
    return len(ticks), len(bad), (first[0] if first else None)


CI_CURATED = ["adc_stuck"]


@pytest.mark.parametrize("name", sorted(b2b_inputs.CURATED) if PROFILE == "c-check" else CI_CURATED)
def test_curated_scenarios_on_the_target_give_identical_outputs_every_tick(target, name):
    ticks, bad, first = run_back_to_back(target, b2b_inputs.CURATED[name])
    assert bad == 0, f"{name}: {bad} of {ticks} ticks differ; first {first}"


def drawn_scenarios(seed: int):
    """The structured scenarios of the host's back-to-back run (b2b_inputs), drawn one after the
    other from a fixed seed with the shapes and ranges of b2b_inputs.scenarios: a plain stream,
    without hypothesis's search (each scenario is seconds on the emulator)."""
    rng = random.Random(seed)
    while True:
        ticks = rng.randint(300, 2500)
        episodes = []
        for _ in range(rng.randint(0, 6)):
            kind = rng.choice(b2b_inputs.KINDS)
            lo, hi = b2b_inputs.LENGTHS.get(kind, b2b_inputs.DEFAULT_LENGTH)
            episodes.append(b2b_inputs.Episode(kind, rng.randint(0, ticks - 1), rng.randint(lo, hi),
                                               rng.randint(0, 2 ** 16)))
        yield b2b_inputs.Scenario(
            seed=rng.getrandbits(32), ticks=ticks, policy=rng.choice((0, 1, 2)), amplitude=rng.uniform(0.05, 3.0),
            speed0=rng.randint(0, C.SPEED_VALID_MAX_COUNT), speed_sweep=rng.random() < 0.5,
            supercap_targets=tuple(rng.uniform(2.5, 11.2) for _ in range(rng.randint(1, 6))),
            supercap_rate=rng.uniform(0.0005, 0.05), episodes=tuple(episodes))


@pytest.mark.skipif(PROFILE != "c-check", reason="the long stream runs in make c-check (EHA_B2B_PROFILE=c-check)")
@pytest.mark.timeout(3600)      # >= 1e5 ticks at a few ms each on the emulator
def test_the_back_to_back_stream_on_the_target_gives_identical_outputs_every_tick(target):
    """After the curated scenarios, drawn ones until the stream holds >= 1e5 ticks."""
    bad_runs = []
    for sc in drawn_scenarios(24):
        if STATS["pil_back_to_back_ticks"] >= B2B_TICKS_MIN:
            break
        ticks, bad, first = run_back_to_back(target, sc)
        if bad:
            bad_runs.append(f"{sc}: {bad} of {ticks} ticks differ; first {first}")
    assert not bad_runs, bad_runs[0]
    assert STATS["pil_back_to_back_ticks"] >= B2B_TICKS_MIN


def test_the_startup_code_leaves_fpscr_at_round_to_nearest_without_flush_to_zero_or_default_nan(target):
    fpscr = target.fpscr
    assert (fpscr >> 22) & 0b11 == 0, f"RMode {(fpscr >> 22) & 3}: round to nearest is 0"
    assert not fpscr & (1 << 24), "FZ set: subnormal results would flush to zero"
    assert not fpscr & (1 << 25), "DN set: NaN operands would give the default NaN"


def test_the_image_names_the_constants_it_was_built_from_and_its_hash(target, pil_image):
    import hashlib
    assert target.c_build_id == f"{C.PARAM_SET_NAME} {C.PARAM_HASH} {C.CALIBRATION_HASH} {C.DESIGN_HASH}"
    assert target.image.sha256 == hashlib.sha256(pil_image.read_bytes()).hexdigest()
    assert f"-icount shift={pil.ICOUNT_SHIFT}" in target.image.qemu_command
    assert "host=127.0.0.1" in target.image.qemu_command


_any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-5.0, 5.0), st.floats(-3e4, 3e4),
                       st.sampled_from((0.0, -0.0, 0.02, -0.02, 1e-300, -1e-300)))


@settings(max_examples=60, derandomize=True, database=None, deadline=None)
@given(st.sampled_from((0, 1, 2)), _any_float, _any_float, _any_float)
def test_the_law_alone_matches_on_the_target_over_any_floats(target, policy, f_des, v_rel, x2_dot):
    """Steps 5-6 in the target's software double (libgcc): the same code and force, or both raise."""
    results = []
    for ctl in (Controller(policy=policy), pil.PilController(policy=policy, target=target)):
        try:
            results.append(("code", ctl.law(f_des, v_rel, x2_dot), _f32.pack(ctl.force_cmd_n)))
        except (ValueError, OverflowError, ZeroDivisionError):
            results.append(("raised",))
    assert results[0] == results[1]


def test_internal_fault_and_reset_on_the_target_match_the_python_tick(target):
    py, arm = Controller(policy=0), pil.PilController(policy=0, target=target)
    for ctl in (py, arm):
        ctl.step(0, array("H", (2048, 2047, 2049, 2000, 2048)), 0, 2000)
    py_fault = py.step(0, array("H", (2048, 2047, 2049, 2000, 2048)), 0, 2000)
    assert arm.step(0, (2048, 2047, 2049, 2000, 2048), 0, 2000) == py_fault
    assert arm.internal_fault() & 0x80
    arm.reset()
    assert arm.fault == 0 and arm.digipot_code == C.DIGIPOT_PASSIVE_CODE
    with pytest.raises(ValueError, match="uint16"):
        arm.step(0, (70000, 0, 0, 0, 0), 0, 0)
    with pytest.raises(ValueError, match="policy"):
        pil.PilController(policy=7, target=target)


def _perturbed_header() -> tuple[str, str]:
    """The generated header with the first LQ gain of the table the tick uses, per drive mode
    (gt_mode_k of the reference page), 0.1 % larger wherever it has the first bin's value:
    (header, what)."""
    text = render_header()
    start = text.index(".gt_mode_k = {")
    m = re.compile(r"\{(-?[0-9.e+-]+)f,").search(text, start)
    old = m.group(1)
    new = repr(struct.unpack("<f", struct.pack("<f", float(old) * 1.001))[0])
    block_end = text.index("\n    .gt_bd = ", start)
    block = text[start:block_end].replace("{" + old + "f,", "{" + new + "f,")
    return text[:start] + block + text[block_end:], f"gt_mode_k[*][*][0] {old} -> {new}"


def test_an_image_with_one_perturbed_constant_is_caught_naming_the_first_difference(pil_image, tmp_path):
    from tools.campaign.firmware import build_image
    header, what = _perturbed_header()
    assert header != render_header()
    image = build_image(tmp_path / "perturbed", header, progress=lambda m: None)
    assert (tmp_path / "perturbed" / HEADER_NAME).read_text(encoding="utf-8") == header
    t = pil.PilTarget(image)
    try:
        # another image (its hash differs), though it names the same constants: the id is the hash
        import hashlib
        assert t.image.sha256 != hashlib.sha256(pil_image.read_bytes()).hexdigest()
        ticks, bad, first, _ = replay_vectors(t, CI_VECTORS[0], stop_at_first=True)
    finally:
        t.close()
    assert bad >= 1, f"{what}: no tick differed"
    assert re.match(rf"{CI_VECTORS[0]}: tick \d+: \w+(\[\d\])?: firmware_py .+, target .+", first), first
    print(f"perturbed {what}: caught at {first}")



def test_a_refused_request_or_a_broken_frame_is_named_and_the_target_keeps_answering(target):
    with pytest.raises(pil.PilLinkError, match="unknown request"):
        target.request(b"Z", "z")
    pil.PilController(policy=0, target=target)
    with pytest.raises(pil.PilLinkError, match="bad length"):
        target.request(b"S\x00", "s")
    body = b"H"
    target.send(pil.cobs_encode(body + bytes([0xDE, 0xAD])) + b"\x00")       # a wrong CRC-16
    with pytest.raises(pil.PilLinkError, match="bad CRC-16"):
        target.receive("h")
    assert target.request(b"H", "h")[:4] == struct.pack("<I", pil.PROTOCOL)   # still there


def test_a_missing_image_names_the_make_target(tmp_path):
    with pytest.raises(pil.PilError, match="make pil"):
        pil.PilController(image=tmp_path / "eha_pil.bin")
