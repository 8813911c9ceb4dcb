"""The fitted MJCF as the prior's own text: every fitted value written into its element and noted, nothing else
moved, and the result compiling to the fitted numbers."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pipeline.records.run import FittedParameter
from pipeline.sim.fitted_mjcf import NOTE, MjcfEditError, annotate

PRIOR = """<mujoco model="corded">
  <!-- a hinge on a cord: the comment a user wrote -->
  <default>
    <joint damping="0.1" stiffness="2"/>
  </default>
  <worldbody>
    <body name="arm">
      <joint name="hinge" axis="0 1 0" armature="0.01"/><geom type="capsule" size="0.01 0.05" mass="0.1"/>
      <site name="a" pos="0.02 0 0"/>
    </body>
    <site name="b" pos="0.02 0 0.1"/>
  </worldbody>
  <tendon>
    <spatial name="cord" stiffness="100" springlength="0.05 0.07">
      <site site="a"/>
      <site site="b"/>
    </spatial>
  </tendon>
  <actuator>
    <motor name="pull" tendon="cord" gear="-1"/>
  </actuator>
</mujoco>
"""


def _fit(changes: dict[tuple[str, str, str, int | None], float]) -> tuple[str, list[FittedParameter]]:
    spec = mujoco.MjSpec.from_string(PRIOR)
    out = []
    for (kind, name, attribute, entry), value in changes.items():
        element = getattr(spec, kind)(name)
        prior = getattr(element, attribute)
        if entry is None:
            before = float(prior)
            setattr(element, attribute, value)
        else:
            before = float(prior[entry])
            prior[entry] = value
        out.append(FittedParameter(name=f"{name}.{attribute}", element=kind, of=name, attribute=attribute, prior=before,
                                   value=value, interval=0.01 * abs(value), flags=("wide",) if entry == 1 else (),
                                   correlated_with=(), entry=entry))
    return spec.to_xml(), out


def test_every_fitted_value_is_written_in_and_noted_and_nothing_else_moves():
    fitted_xml, params = _fit({("joint", "hinge", "stiffness", 0): 2.5, ("joint", "hinge", "armature", None): 0.02,
                               ("tendon", "cord", "springlength", 1): 0.075, ("actuator", "pull", "gear", 0): -0.9})
    text = annotate(PRIOR, fitted_xml, params)
    assert text.count(NOTE) == 3  # one note per element
    for line in PRIOR.splitlines():
        if not any(f'name="{n}"' in line for n in ("hinge", "cord", "pull")):
            assert line in text.splitlines()
    # The joint's stiffness came from its default class: it is set on the element itself, overriding the class.
    assert '<joint name="hinge" axis="0 1 0" armature="0.02" stiffness="2.5"/>' in text
    assert 'springlength="0.05 0.075"' in text and "springlength 0.07 -> 0.075 +/- 0.00075 [wide]" in text
    ours, theirs = mujoco.MjModel.from_xml_string(text), mujoco.MjModel.from_xml_string(fitted_xml)
    for field in ("jnt_stiffness", "dof_damping", "dof_armature", "tendon_stiffness", "tendon_lengthspring",
                  "actuator_gear"):
        np.testing.assert_array_equal(getattr(ours, field), getattr(theirs, field), err_msg=field)
    # The note stands on its own line above the element, at its indentation, where the element had its own line.
    lines = text.splitlines()
    at = next(i for i, line in enumerate(lines) if '<motor name="pull"' in line)
    assert lines[at - 1].startswith("    <!-- " + NOTE) and lines[at - 1].endswith("-->")


def test_a_prior_that_names_an_element_twice_or_not_at_all_is_refused():
    fitted_xml, params = _fit({("joint", "hinge", "armature", None): 0.02})
    with pytest.raises(MjcfEditError, match="names joint 'hinge' 0 times"):
        annotate(PRIOR.replace('name="hinge"', 'name="elbow"'), fitted_xml, params)
