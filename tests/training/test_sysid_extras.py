"""What a prior lacks, declared for sysid (pipeline.training.sysid's extras): a tendon's slack, friction where the
prior has none, an actuator's transmission; each checked against the prior, fitted, written into the MJCF and
recorded in run.json."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from helpers import SIGMA, SLACK, slack_joint
from pipeline import load
from pipeline.cli.main import main
from pipeline.data.dataset import Dataset
from pipeline.kinds import REGISTRY
from pipeline.records.run import RUN_JSON, read_run
from pipeline.runs.checkpoint import load_checkpoint
from pipeline.sim.models import from_xml
from pipeline.training.sysid import SysidConfig, check_extras, fit, fitted, tendon_lengths

# The corded hinge as its nominal model knows it: the cord without a spring.
NOMINAL = slack_joint(stiffness=0.0, springlength=None)


@pytest.fixture(scope="module")
def slack_fit(noisy_slack_joint):
    """The nominal corded hinge fitted to the noisy angles with the cord's slack declared, its stiffness started
    at half the truth's."""
    with Dataset(noisy_slack_joint) as ds:
        return fit(NOMINAL, ds, SysidConfig(trajectories=2, gains=False, rollout_threads=2, observations="q",
                                            slack=("cord",), slack_stiffness=0.5 * SLACK["stiffness"]))


def test_a_declared_slack_is_recovered_within_its_interval(slack_fit):
    by_name = {p.name: p for p in slack_fit.parameters}
    for name, truth in (("cord.springlength_lo", SLACK["lo"]), ("cord.springlength_hi", SLACK["hi"]),
                        ("cord.stiffness", SLACK["stiffness"])):
        p = by_name[name]
        assert abs(p.value / truth - 1) < 0.02, (name, p.value)  # within 2 %, the stiffness from half of it
        assert abs(p.value - truth) < p.interval and not p.flags, (name, p.value, p.interval, p.flags)
    assert (by_name["cord.springlength_lo"].entry, by_name["cord.springlength_hi"].entry) == (0, 1)
    assert by_name["cord.stiffness"].prior == 0  # the nominal cord has no spring
    assert SIGMA * 0.8 < slack_fit.rms_residual < SIGMA * 1.3  # what is left is the sensors' noise


def test_the_fitted_mjcf_holds_the_deadband_and_mujoco_honours_it(slack_fit):
    # No passive force from the cord while its length is within [lo, hi]; beyond, Hooke's law from the edge
    # passed, along the cord's moment arm: MuJoCo's own ten_length, ten_J and qfrc_passive.
    by_name = {p.name: p.value for p in slack_fit.parameters}
    mj = mujoco.MjModel.from_xml_string(slack_fit.xml)
    (lo, hi), k = mj.tendon_lengthspring[0], mj.tendon_stiffness[0]
    np.testing.assert_allclose([lo, hi, k], [by_name["cord.springlength_lo"], by_name["cord.springlength_hi"],
                                             by_name["cord.stiffness"]], rtol=1e-5)  # MJCF text: 6 digits
    slack = mujoco.MjModel.from_xml_string(slack_fit.xml)
    slack.tendon_stiffness[:] = 0  # the same hinge with a cord that never pulls
    d, d_slack, seen = mujoco.MjData(mj), mujoco.MjData(slack), set()
    for q in np.linspace(-1.2, 1.0, 45):
        d.qpos[:] = d_slack.qpos[:] = q
        mujoco.mj_forward(mj, d)
        mujoco.mj_forward(slack, d_slack)
        length, arm = d.ten_length[0], d.ten_J.ravel()[0]  # one tendon, one dof: ten_J is dL/dq
        beyond = hi if length > hi else lo if length < lo else length
        seen.add(float(np.sign(length - beyond)))
        cord = d.qfrc_passive - d_slack.qfrc_passive
        np.testing.assert_allclose(cord, [-k * (length - beyond) * arm], rtol=1e-9, atol=1e-12)
    assert seen == {-1.0, 0.0, 1.0}  # below the band, within it and beyond it


def test_a_slacks_band_is_bounded_by_the_lengths_seen_so_that_lo_never_passes_hi(noisy_slack_joint):
    spec = mujoco.MjSpec.from_string(NOMINAL)
    with Dataset(noisy_slack_joint) as ds:
        q = ds.read("train", ["q_obs"], trajectories=slice(0, 2))["q_obs"]
    lengths = tendon_lengths(spec.compile(), q)[..., 0]
    by_name = {p.name: p for p in fitted(spec, SysidConfig(slack=("cord",)), q)[0]}
    lo, hi, k = by_name["cord.springlength_lo"], by_name["cord.springlength_hi"], by_name["cord.stiffness"]
    assert (lo.lo, hi.hi) == (lengths.min(), lengths.max()) and lo.hi == hi.lo  # they meet in the middle
    assert lo.lo < lo.start < lo.hi and hi.lo < hi.start < hi.hi
    assert (k.lo, k.start, k.hi) == (1000.0 / 4, 1000.0, 1000.0 * 4)  # slack_stiffness within bound_factor
    with pytest.raises(ValueError, match="give the joint angles q"):
        fitted(spec, SysidConfig(slack=("cord",)))


def test_a_declared_transmission_is_fitted_as_an_efficiency_also_where_the_gains_are_held():
    spec = mujoco.MjSpec.from_string(load("finger").xml)  # every motor's gear -1: ctrl is the tendon's tension
    gears = {p.name: p for p in fitted(spec, SysidConfig(gains=False, transmission=("flexor",)))[0]
             if p.attribute == "gear"}
    assert list(gears) == ["flexor.gear"]
    flexor = gears["flexor.gear"]
    assert (flexor.prior, flexor.lo, flexor.hi) == (-1.0, -1.0, -0.25)  # |gear| within [1 / f, 1] of the prior's
    assert flexor.lo < flexor.start < flexor.hi  # off the bound it would start on
    gears = {p.name: p for p in fitted(spec, SysidConfig(transmission=("flexor",)))[0] if p.attribute == "gear"}
    assert (gears["flexor.gear"].lo, gears["flexor.gear"].hi) == (-1.0, -0.25)
    assert (gears["extensor.gear"].lo, gears["extensor.gear"].hi) == (-4.0, -0.25)  # the gains' own bound


@pytest.mark.parametrize(("prior", "cfg", "message"), [
    (NOMINAL, dict(slack=("flexor",)), r"^slack: 'flexor' is no tendon of the prior; expected among cord$"),
    (slack_joint(), dict(slack=("cord",)), r"^slack: cord already has a spring or a deadband in the prior "
                                           r"\(stiffness 100 N/m, springlength 0.11 0.16\)"),
    (NOMINAL, dict(friction=("knee",)), r"^friction: 'knee' is no joint of the prior; expected among hinge$"),
    (slack_joint(0.0, None, frictionloss=0.01), dict(friction=("hinge",)),
     r"^friction: hinge already has dry friction in the prior \(frictionloss 0.01 N m\)"),
    (NOMINAL, dict(transmission=("cord",)), r"^transmission: 'cord' is no actuator of the prior; expected among "
                                            r"torque$"),
])
def test_an_extra_the_prior_cannot_take_is_refused_in_one_line_and_nothing_is_written(
        noisy_slack_joint, tmp_path, prior, cfg, message):
    (tmp_path / "prior.xml").write_text(prior)
    out = tmp_path / "runs" / "sysid"
    with pytest.raises(ValueError, match=message) as err:
        config = SysidConfig(prior=str(tmp_path / "prior.xml"), observations="q", rollout_threads=1, **cfg)
        REGISTRY["sysid"].train(config, noisy_slack_joint, out)
    assert "\n" not in str(err.value) and not (tmp_path / "runs").exists()


def test_extras_the_finger_cannot_take_are_refused_naming_why():
    finger = load("finger").mj
    for cfg, message in ((dict(slack=("couple_mcp_pip",)), r"^slack: couple_mcp_pip is a fixed tendon"),
                         (dict(friction=("dip",)), r"^friction: dip follows another joint through an equality"),
                         (dict(slack=("flexr",)), r"expected among flexor, extensor, abductor, adductor$"),
                         (dict(friction=("flexor",)), r"expected among mcp_abd, mcp, pip$")):
        with pytest.raises(ValueError, match=message) as err:
            check_extras(finger, SysidConfig(**cfg))
        assert "\n" not in str(err.value)
    plant = load("finger_plant").mj  # its tendons slack already, its joints with friction
    with pytest.raises(ValueError, match=r"^slack: flexor already has a spring or a deadband in the prior "
                                         r"\(stiffness 3000 N/m, springlength 0.066 0.102\)"):
        check_extras(plant, SysidConfig(slack=("flexor",)))
    with pytest.raises(ValueError, match=r"^friction: mcp already has dry friction in the prior"):
        check_extras(plant, SysidConfig(friction=("mcp",)))
    with pytest.raises(ValueError, match=r"^slack names each tendon once, got flexor,flexor$"):
        SysidConfig(slack=("flexor", "flexor"))
    with pytest.raises(ValueError, match=r"^friction_start and friction_max must be 0 < start < max"):
        SysidConfig(friction_start=0.2, friction_max=0.1)
    assert SysidConfig(slack="flexor, extensor").slack == ("flexor", "extensor")  # as --set sysid:slack=... gives it


def test_the_extras_named_on_the_command_line_are_fitted_written_and_recorded(noisy_slack_joint, tmp_path, capsys):
    prior, out = tmp_path / "prior.xml", tmp_path / "sysid"
    prior.write_text(NOMINAL)
    argv = ["train", "--data", str(noisy_slack_joint), "--learner", "sysid", "--out", str(out), "--quiet",
            "--prior", str(prior), "--observations", "q", "--rollout-threads", "1", "--sysid-trajectories", "1",
            "--sysid-iters", "2", "--no-sysid-gains", "--sysid-slack", "cord", "--sysid-friction", "hinge",
            "--sysid-transmission", "torque"]
    assert main(argv) == 0
    run = read_run(out)
    by_name = {p.name: p for p in run.fit.parameters}
    assert set(by_name) == {"hinge.stiffness", "hinge.damping", "hinge.armature", "hinge.frictionloss",
                            "cord.springlength_lo", "cord.springlength_hi", "cord.stiffness", "torque.gear"}
    assert all(p.interval > 0 for p in by_name.values())  # each with its 95 % interval
    assert by_name["hinge.frictionloss"].prior == 0 and 0 <= by_name["hinge.frictionloss"].value <= 0.1
    assert 1 / 4 <= by_name["torque.gear"].value <= 1  # an efficiency of the prior's gear 1
    recorded = json.loads((out / RUN_JSON).read_text())
    assert (recorded["train_config"]["slack"], recorded["train_config"]["friction"],
            recorded["train_config"]["transmission"]) == (["cord"], ["hinge"], ["torque"])
    mj = from_xml(load_checkpoint(out / "checkpoint.pt")["xml"])  # the fit's MJCF holds every extra
    names = ("cord.springlength_lo", "cord.springlength_hi", "cord.stiffness", "hinge.frictionloss", "torque.gear")
    np.testing.assert_allclose([*mj.tendon_lengthspring[0], mj.tendon_stiffness[0], mj.dof_frictionloss[0],
                                mj.actuator_gear[0, 0]], [by_name[n].value for n in names], rtol=1e-5)  # 6 digits
    capsys.readouterr()
    assert main([*argv[:6], str(tmp_path / "refused"), *argv[7:-1], "hinge"]) == 1  # --sysid-transmission hinge
    err = capsys.readouterr().err
    assert err == "error: transmission: 'hinge' is no actuator of the prior; expected among torque\n"
    assert not (tmp_path / "refused").exists()
