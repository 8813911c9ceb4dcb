"""Ground-truth datasets: schema, determinism, exactness against MuJoCo, splits, atomic writes."""

from __future__ import annotations

import dataclasses
import json
import pickle

import h5py
import mujoco
import numpy as np
import pytest
import torch

from pipeline import load
from pipeline.cli.main import main
from pipeline.data.dataset import SCHEMA_VERSION, SPLIT_ARRAYS, Dataset, DatasetError
from pipeline.data.generate import prepare
from pipeline.data.writer import write
from pipeline.sim.excitation import joint_box, natural_frequency
from pipeline.sim.plan import DataConfig, conservative_config, conservative_seconds, plan
from pipeline.sim.simulate import coverage, generate, paper_table, rollout_records, simulate

SMALL = DataConfig(trajectories=10, seconds=1.0, seed=7)
DEFAULT_MODELS = ("joint", "finger", "hand")


@pytest.fixture(scope="module", params=DEFAULT_MODELS)
def small(request, tmp_path_factory):
    """A small dataset of each default model, written and reopened."""
    model = load(request.param)
    splits, p = generate(model, SMALL)
    path = tmp_path_factory.mktemp("data") / f"{request.param}.h5"
    table = paper_table(model) if model.mj.nv == 1 else None
    write(path, model, SMALL, splits, p, paper_table=table)
    return model, splits, p, Dataset(path)


def test_schema_dtypes_and_shapes(small):
    model, splits, _, ds = small
    mj = model.mj
    assert ds.attrs["schema_version"] == SCHEMA_VERSION
    for key in ("model_name", "model_sha256", "mujoco_version", "timestep", "record_every", "integrator",
                "seed", "config", "joint_names", "actuator_names"):
        assert key in ds.attrs, key
    assert ds.attrs["model_sha256"] == model.sha256 and ds.attrs["mujoco_version"] == mujoco.__version__
    assert ds.attrs["integrator"] == "RK4" and ds.attrs["seed"] == 7
    assert DataConfig.from_json(ds.attrs["config"]) == SMALL
    assert ds.model_xml == model.xml
    assert set(ds.splits) == {"train", "val", "test", "test_ood"}
    T = round(SMALL.seconds / (mj.opt.timestep * SMALL.record_every)) + 1
    with h5py.File(ds.path) as f:
        for split in ds.splits:
            g = f[split]
            n = g.attrs["trajectories"]
            assert g["time"].shape == (T,)
            for key in SPLIT_ARRAYS:
                d = g[key]
                assert d.dtype == np.float64, key
                dim = {"q": mj.nq, "ctrl": mj.nu}.get(key, mj.nv)
                expected = (n, T) if key.startswith("energy") else (n, T, dim)
                assert d.shape == expected, key
                assert d.chunks == (1, *d.shape[1:]) and d.compression == "gzip", key
            assert len(g["excitation"]) == n
            has_reduced = mj.neq > 0
            assert ("p_ind" in g) == has_reduced
    if mj.nv == 1:
        assert ds.root("paper_table").shape == (750, 4)


def test_reader_returns_numpy_and_torch_and_survives_pickle(small):
    import torch

    _, splits, _, ds = small
    a = ds.read("train", ["q", "p"])
    np.testing.assert_array_equal(a["q"], splits["train"]["q"])
    t = ds.read("test", ["p"], torch=True, dtype=torch.float32)["p"]
    assert t.dtype == torch.float32 and tuple(t.shape) == splits["test"]["p"].shape
    clone = pickle.loads(pickle.dumps(ds))  # what a DataLoader worker receives
    np.testing.assert_array_equal(clone.read("val", ["qdot"])["qdot"], splits["val"]["qdot"])
    picked = ds.read("train", ["q"], trajectories=np.array([3, 0]))["q"]
    np.testing.assert_array_equal(picked, splits["train"]["q"][[3, 0]])
    with pytest.raises(DatasetError, match="no split 'bogus'"):
        ds.read("bogus")


def test_same_seed_same_arrays_other_seed_differs():
    model = load("finger")
    cfg = DataConfig(trajectories=4, seconds=0.3, seed=1)
    a, _ = generate(model, cfg)
    b, _ = generate(model, cfg)
    c, _ = generate(model, dataclasses.replace(cfg, seed=2))
    for split in a:
        for key in a[split]:
            np.testing.assert_array_equal(a[split][key], b[split][key])
    assert not np.array_equal(a["train"]["q"], c["train"]["q"])


def test_thread_count_does_not_change_results():
    model = load("finger")
    cfg = DataConfig(trajectories=6, seconds=0.3, seed=1)
    one, _ = generate(model, dataclasses.replace(cfg, threads=1))
    two, _ = generate(model, dataclasses.replace(cfg, threads=2))
    for split in one:
        np.testing.assert_array_equal(one[split]["q"], two[split]["q"])


def test_rollout_records_subsamples_and_starts_every_trajectory_cold():
    model = load("finger")
    mj = model.mj
    p = plan(model, DataConfig(trajectories=3, seconds=0.1, seed=5, split_fractions=(1.0, 0.0, 0.0), ood_fraction=0))
    from pipeline.sim.simulate import initial_states

    state0 = initial_states(mj, p.qpos0["train"], p.qvel0["train"])
    states = rollout_records(mj, state0, p.ctrl["train"], 5, threads=1)
    assert states.shape == (3, p.ctrl["train"].shape[1], state0.shape[1])
    np.testing.assert_array_equal(states[:, 0], state0)
    # one thread runs all three in turn; each alone from a cold start gives the same (no warm start
    # is carried from one trajectory to the next)
    for b in range(3):
        alone = rollout_records(mj, state0[b : b + 1], p.ctrl["train"][b : b + 1], 5, threads=1)
        np.testing.assert_array_equal(alone[0], states[b])



@pytest.mark.parametrize("name", DEFAULT_MODELS)
def test_batched_rollout_equals_naive_step_loop_bit_for_bit(name):
    model = load(name)
    mj = model.mj
    p = plan(model, DataConfig(trajectories=3, seconds=0.2, seed=5, split_fractions=(1.0, 0.0, 0.0), ood_fraction=0))
    k = 10
    arrays = simulate(model, p.qpos0["train"], p.qvel0["train"], p.ctrl["train"], record_every=k, threads=2)
    data = mujoco.MjData(mj)
    for b in range(3):
        mujoco.mj_resetData(mj, data)
        data.qpos[:], data.qvel[:] = p.qpos0["train"][b], p.qvel0["train"][b]
        T = p.ctrl["train"].shape[1]
        for t in range(1, T):
            data.ctrl[:] = p.ctrl["train"][b, t - 1]
            for _ in range(k):
                mujoco.mj_step(mj, data)
            np.testing.assert_array_equal(arrays["q"][b, t], data.qpos)
            np.testing.assert_array_equal(arrays["qdot"][b, t], data.qvel)


def _model_from_file(ds: Dataset) -> mujoco.MjModel:
    mj = mujoco.MjModel.from_xml_string(ds.model_xml)  # independent of pipeline.load
    mj.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    return mj


def test_momentum_energy_and_forces_match_mujoco_from_stored_mjcf(small):
    _, _, _, ds = small
    mj = _model_from_file(ds)
    data = mujoco.MjData(mj)
    arrays = ds.read("test")
    mass = np.zeros((mj.nv, mj.nv))
    for b in range(arrays["q"].shape[0]):
        for t in range(0, arrays["q"].shape[1], 7):
            data.qpos[:], data.qvel[:], data.ctrl[:] = arrays["q"][b, t], arrays["qdot"][b, t], arrays["ctrl"][b, t]
            mujoco.mj_forward(mj, data)
            mujoco.mj_fullM(mj, data, mass)
            np.testing.assert_allclose(arrays["p"][b, t], mass @ data.qvel, rtol=1e-12, atol=1e-14)
            assert arrays["energy_kinetic"][b, t] == pytest.approx(data.energy[1], rel=1e-12, abs=1e-15)
            assert arrays["energy_potential"][b, t] == pytest.approx(data.energy[0], rel=1e-12, abs=1e-15)
            np.testing.assert_allclose(arrays["qacc"][b, t], data.qacc, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(arrays["qfrc_passive"][b, t], data.qfrc_passive, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(arrays["qfrc_actuator"][b, t], data.qfrc_actuator, rtol=1e-12, atol=1e-14)


def _central_difference_bound(mj: mujoco.MjModel, dt: float) -> float:
    """Relative error of a central difference of a free response sampled every ``dt``.

    A component at angular frequency w errs by (w dt)^2 / 6 relative; a free response holds no
    content faster than the highest natural frequency (damping only slows it).
    """
    return (natural_frequency(mj).max() * dt) ** 2 / 6


@pytest.mark.parametrize("pair", [("p", "pdot"), ("qdot", "qacc"), ("p_ind", "pdot_ind")])
def test_derivatives_match_central_differences(small, pair):
    """On free responses (constant control: actuated runs hold controls piecewise constant, so
    p' jumps at every record and a central difference averages the two sides)."""
    _, _, _, ds = small
    value, rate = pair
    if value not in ds.arrays_in["test"]:
        pytest.skip("no equality coupling in this model")
    mj = _model_from_file(ds)
    errors, norms = [], []
    mid_r, half_r = joint_box(mj)
    for split in ds.splits:
        free = [i for i, e in enumerate(ds.excitation(split)) if e["kind"].startswith("free")]
        if not free:
            continue
        a = ds.read(split, [value, rate, "q"], trajectories=np.array(free))
        cd = (a[value][:, 2:] - a[value][:, :-2]) / (2 * ds.dt)
        mid = a[rate][:, 1:-1]
        # a joint limit is a stiff, non-smooth event: leave out samples at one
        q = a["q"][:, 1:-1]
        inside = np.all(np.abs(q - mid_r[: mj.nq]) < 0.98 * half_r[: mj.nq], axis=-1)
        errors.append((cd - mid)[inside])
        norms.append(mid[inside])
    assert errors, "no free-response trajectory in the small dataset"
    err = np.linalg.norm(np.concatenate(errors)) / np.linalg.norm(np.concatenate(norms))
    bound = 3 * _central_difference_bound(mj, ds.dt)
    assert err < bound, f"relative central-difference error {err:.2e} > {bound:.2e}"


def test_reduced_momentum_is_jt_m_j_qdot(small):
    _, _, _, ds = small
    if not ds.has("constraint_matrix"):
        pytest.skip("no equality coupling in this model")
    mj = _model_from_file(ds)
    A = ds.root("constraint_matrix")
    a = ds.read("test", ["q", "qdot_ind", "p_ind", "q_ind"])
    data = mujoco.MjData(mj)
    mass = np.zeros((mj.nv, mj.nv))
    for b in range(a["q"].shape[0]):
        for t in (0, 50, 100):
            data.qpos[:] = a["q"][b, t]
            mujoco.mj_forward(mj, data)
            mujoco.mj_fullM(mj, data, mass)
            np.testing.assert_allclose(a["p_ind"][b, t], A.T @ mass @ A @ a["qdot_ind"][b, t], rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(A @ a["q_ind"][b, t], a["q"][b, t], atol=1e-3)  # soft equality


def test_initial_states_lie_on_the_equality_manifold(small):
    _, _, _, ds = small
    if not ds.has("constraint_matrix"):
        pytest.skip("no equality coupling in this model")
    A = ds.root("constraint_matrix")
    for split in ds.splits:
        a = ds.read(split, ["q", "qdot", "q_ind", "qdot_ind"])
        np.testing.assert_allclose(a["q"][:, 0], a["q_ind"][:, 0] @ A.T, atol=1e-15)
        np.testing.assert_allclose(a["qdot"][:, 0], a["qdot_ind"][:, 0] @ A.T, atol=1e-15)


def test_controls_stay_within_ctrlrange(small):
    model, splits, _, _ = small
    lo, hi = model.mj.actuator_ctrlrange.T
    for arrays in splits.values():
        assert np.all(arrays["ctrl"] >= lo) and np.all(arrays["ctrl"] <= hi)


def test_free_response_never_gains_energy(small):
    _, _, _, ds = small
    for split in ds.splits:
        free = [i for i, e in enumerate(ds.excitation(split)) if e["kind"].startswith("free")]
        if not free:
            continue
        a = ds.read(split, ["energy_kinetic", "energy_potential"], trajectories=np.array(free))
        energy = a["energy_kinetic"] + a["energy_potential"]
        assert np.all(np.diff(energy, axis=1) <= 1e-12 * np.abs(energy[:, :1]))


def test_test_ood_lies_outside_the_training_ranges(small):
    model, _, p, ds = small
    mj = model.mj
    cfg = ds.config
    from pipeline.sim.constraints import reduction

    ind = reduction(mj).independent
    mid, half = joint_box(mj)
    qadr = mj.jnt_qposadr[ind]

    def amplitude(q0: np.ndarray) -> np.ndarray:
        return np.abs((q0[:, qadr] - mid[ind]) / half[ind]).max(axis=1)

    for split in ("train", "val", "test"):
        assert np.all(amplitude(p.qpos0[split]) <= cfg.train_amplitude[1] + 1e-12)
        bands = [e["max_frequency_hz"] for e in p.excitation[split] if "max_frequency_hz" in e]
        assert all(f <= cfg.train_band_hz[1] for f in bands)
    assert np.all(amplitude(p.qpos0["test_ood"]) > cfg.train_amplitude[1])
    ood_bands = [e["max_frequency_hz"] for e in p.excitation["test_ood"] if "max_frequency_hz" in e]
    assert ood_bands and all(f > cfg.train_band_hz[1] for f in ood_bands)


def test_noise_controls_are_band_limited():
    mj = load("finger").mj
    from pipeline.sim.excitation import Band, controls

    rng = np.random.default_rng(0)
    dt, n = 0.01, 4000
    u, params = controls(mj, rng, "noise", n, dt, Band((0, 0.5), (0.5, 1.0)))
    spectrum = np.abs(np.fft.rfft(u - u.mean(axis=0), axis=0)) ** 2
    freqs = np.fft.rfftfreq(n, dt)
    above = spectrum[freqs > params["cutoff_hz"] + 0.05].sum() / spectrum.sum()
    assert above < 1e-2  # leakage of a finite window only


def test_paper_table_is_the_damped_joint():
    model = load("joint")
    table = paper_table(model)
    q, p, qd, pd = table.T
    mj = model.mj
    J, B, K = 0.523, mj.dof_damping[0], mj.jnt_stiffness[0]
    np.testing.assert_allclose(qd, p / J, rtol=1e-8)
    np.testing.assert_allclose(pd, -K * q - B * qd, rtol=1e-9, atol=1e-12)
    assert table[0, 0] == 1.0 and table[0, 1] == 0.0


def test_coverage_counts_visited_bins():
    mj = load("joint").mj
    q = np.linspace(-np.pi / 2, 0, 1000)[:, None]  # half the nominal range
    assert coverage(mj, q)["hinge"] == pytest.approx(0.5, abs=0.03)


def test_interrupted_write_leaves_nothing_and_keeps_existing(tmp_path, monkeypatch):
    model = load("joint")
    cfg = DataConfig(trajectories=4, seconds=0.2)
    splits, p = generate(model, cfg)
    target = tmp_path / "joint.h5"
    write(target, model, cfg, splits, p)
    before = target.read_bytes()
    calls = {"n": 0}
    original = h5py.Group.create_dataset

    def failing(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 5:
            raise RuntimeError("injected failure mid-write")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with pytest.raises(RuntimeError, match="injected"):
        write(target, model, cfg, splits, p, overwrite=True)
    assert target.read_bytes() == before
    fresh = tmp_path / "fresh.h5"
    calls["n"] = 0
    with pytest.raises(RuntimeError, match="injected"):
        write(fresh, model, cfg, splits, p)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["joint.h5"]


def test_other_schema_version_is_rejected(tmp_path):
    model = load("joint")
    cfg = DataConfig(trajectories=4, seconds=0.2)
    splits, p = generate(model, cfg)
    path = write(tmp_path / "old.h5", model, cfg, splits, p)
    with h5py.File(path, "a") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(DatasetError, match=f"schema_version {SCHEMA_VERSION + 1}, this reader reads {SCHEMA_VERSION}"):
        Dataset(path)


def test_not_hdf5_is_rejected(tmp_path):
    path = tmp_path / "junk.h5"
    path.write_text("not hdf5")
    with pytest.raises(DatasetError, match="junk.h5"):
        Dataset(path)


def _cli_error(capsys, *argv: str) -> str:
    assert main(["data", *argv, "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


def test_cli_writes_a_dataset(tmp_path, capsys):
    out = tmp_path / "finger.h5"
    assert main(["data", "--model", "finger", "--out", str(out), "--trajectories", "4", "--seconds", "0.2",
                 "--seed", "3", "--record-every", "5", "--mix", "noise=1,free=1", "--split", "0.5,0.25,0.25",
                 "--ood-fraction", "0.5", "--rollout-threads", "1", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "coverage" in printed and "pip" in printed
    ds = Dataset(out)
    assert ds.attrs["record_every"] == 5 and ds.trajectories("test_ood") == 2
    assert {e["kind"] for s in ds.splits for e in ds.excitation(s)} <= {"noise", "free"}
    assert json.loads(ds.attrs["config"])["seed"] == 3


def test_cli_bad_inputs_are_one_line_and_touch_nothing(tmp_path, capsys):
    existing = tmp_path / "keep.h5"
    existing.write_bytes(b"precious")
    bad_xml = tmp_path / "bad.xml"
    bad_xml.write_text("<mujoco><worldbody>")
    rigid = tmp_path / "rigid.xml"
    rigid.write_text('<mujoco><worldbody><geom size="1"/></worldbody></mujoco>')
    out = str(tmp_path / "new.h5")
    assert "unknown model 'elbow'" in _cli_error(capsys, "--model", "elbow", "--out", out)
    assert "missing.xml" in _cli_error(capsys, "--model", str(tmp_path / "missing.xml"), "--out", out)
    assert "bad.xml" in _cli_error(capsys, "--model", str(bad_xml), "--out", out)
    assert "no joints" in _cli_error(capsys, "--model", str(rigid), "--out", out)
    assert "trajectories must be positive" in _cli_error(capsys, "--model", "joint", "--out", out,
                                                         "--trajectories", "0")
    assert "seconds must be positive" in _cli_error(capsys, "--model", "joint", "--out", out, "--seconds", "-1")
    assert "at least one record interval" in _cli_error(capsys, "--model", "joint", "--out", out, "--seconds", "0.005")
    assert "train split would be empty" in _cli_error(capsys, "--model", "joint", "--out", out, "--trajectories", "2",
                                                      "--split", "0.2,0.4,0.4")
    assert "does not exist" in _cli_error(capsys, "--model", "joint", "--out", str(tmp_path / "no" / "x.h5"))
    assert "--overwrite" in _cli_error(capsys, "--model", "joint", "--out", str(existing))
    assert existing.read_bytes() == b"precious"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["bad.xml", "keep.h5", "rigid.xml"]


def test_cli_conservative_variant_dataset(tmp_path, capsys):
    out = tmp_path / "jc.h5"
    assert main(["data", "--model", "joint", "--conservative", "--out", str(out), "--trajectories", "4",
                 "--seconds", "1", "--quiet"]) == 0
    ds = Dataset(out)
    assert ds.attrs["model_name"] == "joint_conservative" and ds.conservative  # the protocol is recorded
    mj = mujoco.MjModel.from_xml_string(ds.model_xml)
    assert not mj.dof_damping.any()
    assert {e["kind"] for s in ds.splits for e in ds.excitation(s)} <= {"free", "free_velocity"}
    a = ds.read("train", ["energy_kinetic", "energy_potential"])
    energy = a["energy_kinetic"] + a["energy_potential"]
    np.testing.assert_allclose(energy, np.broadcast_to(energy[:, :1], energy.shape), rtol=1e-9)
    assert "free responses only" in _cli_error(capsys, "--model", "joint", "--conservative", "--out",
                                               str(tmp_path / "x.h5"), "--mix", "noise=1")


# An ideal mass-spring from outside the project: H = q^2 + p^2 with J = 0.5, K = 2 (w = 2 rad/s).
MASS_SPRING_XML = """
<mujoco model="mass_spring">
  <option timestep="0.001" integrator="RK4"/>
  <worldbody>
    <body name="mass">
      <joint name="x" type="slide" axis="1 0 0" stiffness="2" damping="0.3" armature="0.5"/>
      <geom type="sphere" size="0.01" mass="1e-9" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator><motor name="push" joint="x" ctrlrange="-1 1"/></actuator>
</mujoco>
"""


def test_conservative_protocol_is_computed_from_any_model(tmp_path, capsys):
    spring = tmp_path / "mass_spring.xml"
    spring.write_text(MASS_SPRING_XML)
    model, cfg = prepare(load(spring), conservative_protocol=True)
    period = 2 * np.pi / 2.0  # sqrt(K / J) = 2 rad/s
    assert cfg.seconds == pytest.approx(320.0)  # 100 periods (314.16 s) rounded up to two digits
    assert cfg.seconds >= 100 * period and cfg.conservative and not model.mj.dof_damping.any()
    assert {k for k, w in cfg.mix if w > 0} == {"free", "free_velocity"}
    assert conservative_seconds(load("joint").mj) == 400.0  # 100 x 3.99 s
    out = tmp_path / "ms.h5"
    assert main(["data", "--model", str(spring), "--conservative", "--trajectories", "4", "--seconds", "2",
                 "--out", str(out), "--quiet"]) == 0
    ds = Dataset(out)
    assert ds.conservative and {e["kind"] for s in ds.splits for e in ds.excitation(s)} <= {"free", "free_velocity"}
    assert not np.any(ds.read("train", ["ctrl"])["ctrl"])
    with pytest.raises(ValueError, match="no restoring force"):
        conservative_config(mujoco.MjModel.from_xml_string(MASS_SPRING_XML.replace('stiffness="2"', "")))


@pytest.mark.parametrize("name", ["joint", "finger"])
def test_coordinates_are_annotates_values_without_the_dynamics(name):
    import mujoco as mj_module

    from pipeline.sim import constraints
    from pipeline.sim.simulate import annotate, coordinates, initial_states

    model = load(name)
    mj = model.mj
    p = plan(model, DataConfig(trajectories=2, seconds=0.2, seed=5, split_fractions=(1.0, 0.0, 0.0), ood_fraction=0))
    states = rollout_records(mj, initial_states(mj, p.qpos0["train"], p.qvel0["train"]), p.ctrl["train"], 10)
    red = constraints.reduction(mj)
    full = annotate(mj, mj_module.MjData(mj), states, p.ctrl["train"], red)
    light = coordinates(mj, states, red)
    assert set(light) == {"q", "qdot", "p"} | ({"q_ind", "qdot_ind", "p_ind"} if mj.neq else set())
    for key, value in light.items():
        np.testing.assert_array_equal(value, full[key], err_msg=key)


def test_windows_are_the_files_records_and_the_same_from_dataloader_workers(joint_h5):
    from torch.utils.data import DataLoader

    from pipeline.data.windows import Windows

    windows = Windows(joint_h5, "val", steps=5, stride=7, dtype=torch.float64)
    with Dataset(joint_h5) as ds:
        a = ds.read("val", ["q", "p", "ctrl"])
        length = len(ds.time("val"))
    assert len(windows) == ds.trajectories("val") * ((length - 1 - 5) // 7 + 1)
    item = windows[len(windows) - 1]  # the last window of the last trajectory
    t, s = int(item["trajectory"]), int(item["start"])
    assert s + 5 <= length - 1
    np.testing.assert_array_equal(item["x0"].numpy(), np.concatenate([a["q"][t, s], a["p"][t, s]]))
    np.testing.assert_array_equal(item["x1"].numpy(), np.concatenate([a["q"][t, s + 5], a["p"][t, s + 5]]))
    np.testing.assert_array_equal(item["u"].numpy(), a["ctrl"][t, s:s + 5])
    alone = [b["x1"] for b in DataLoader(windows, batch_size=16)]
    workers = [b["x1"] for b in DataLoader(windows, batch_size=16, num_workers=2)]
    torch.testing.assert_close(torch.cat(workers), torch.cat(alone), rtol=0, atol=0)
    with pytest.raises(ValueError, match="steps and stride must be >= 1"):
        Windows(joint_h5, steps=0)
    with pytest.raises(ValueError, match="need trajectories longer"):
        Windows(joint_h5, steps=10_000)
    with pytest.raises(IndexError):
        windows[len(windows)]
