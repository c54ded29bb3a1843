"""Generate the large shipped model: a hand of four two-joint fingers and 16 tendons.

`python -m tendon_actuator_sim.hand_model` rewrites `models/hand16.xml` and
`config/hand16.yaml` (the shipped files are this module's output; a test checks it).

Each finger has a proximal joint (`<f>_mcp`) and a distal one (`<f>_pip`), flexion only
(0 to 1.4 rad, positive bending the finger down, towards -z). Four tendons per finger:
`<f>_mcp_flexor`/`<f>_mcp_extensor` wrap the proximal joint's pulleys (8 mm) and end on
them; `<f>_pip_flexor`/`<f>_pip_extensor` wrap those, run through a sheath on the
proximal phalanx, wrap the distal joint's pulleys (6 mm) and end there, so they act on
both joints, as a finger's deep flexor does. Each joint has a flexor and an extensor
pulley, off its axis along the phalanx (`_ECCENTRIC`): a flexor's moment arm grows with
flexion as a finger's does (mcp 8.1 -> 9.7 mm over 0.05-1.35 rad), an extensor's grows
faster (8.3 -> 13.5 mm), so that equal tensions stiffen the joint (positive stiffness
under co-contraction, 0.1-0.17 N m/rad at 40 N on every tendon at 0.05-0.7 rad;
test_robot_posture.py pushes each finger and sees it come back). Phalanges 60 g / 50 mm
and 40 g / 40 mm, joint damping 0.02 N m s/rad. The joint limits are stiff (solreflimit
2 ms, twice the timestep): a finger's inertia is so small next to 50 N on its tendons
that MuJoCo's default limit (20 ms) lets a joint through by a radian or more.
"""

from __future__ import annotations

import argparse
import math
import os
from typing import List

FINGERS = ('index', 'middle', 'ring', 'little')
SPACING = 0.025     # m between fingers
R_MCP, R_PIP = 0.008, 0.006   # pulley radii (m)
L_PROX, L_DIST = 0.05, 0.04   # phalanx lengths (m)
M_PROX, M_DIST = 0.06, 0.04   # phalanx masses (kg)

#: Each joint has two pulleys, fixed to the phalanx it moves, one per side, of the same
#: radius and offset along the phalanx from the joint's axis by these fractions of the
#: radius: the flexor's 0.2 distal, so that its moment arm grows with flexion as a
#: finger's does (8 -> 9.6 mm at the mcp), the extensor's 0.5 proximal, so that its arm
#: grows with flexion too, and faster (8 -> 12 mm). Under co-contraction (equal tensions)
#: the joint then has positive stiffness: T (0.5 - 0.2) R cos(q) per pair, 0.1 N m/rad at
#: 40 N on the mcp, the more the harder the pair pulls. Each tendon arrives tangent to its
#: pulley (the side site, outside, picks the side) and is fixed on it 30 degrees on.
_ECCENTRIC = {'flexor': 0.2, 'extensor': -0.7}
_SIDE = {'flexor': -1.0, 'extensor': 1.0}
_SIN, _COS = math.sin(math.radians(100.0)), math.cos(math.radians(100.0))
#: Joint damping (N m s/rad): about twice critical for a whole finger about its mcp on
#: its co-contraction stiffness at 40 N (0.1 N m/rad on ~2.5e-4 kg m^2: critical is
#: 2 sqrt(k I) = 0.01); the first hand's 0.005 was half critical, and its fingers swayed.
DAMPING = 0.02


def _pulley(name: str, radius: float, width: float) -> List[str]:
    """The flexor's and the extensor's pulley of one joint, and where each tendon ends."""
    out = []
    for side in ('flexor', 'extensor'):
        c = _ECCENTRIC[side] * radius
        out.append(f'<geom name="{name}_{side}_pulley" type="cylinder" '
                   f'fromto="{c:g} {-width:g} 0  {c:g} {width:g} 0" size="{radius:g}" '
                   'rgba=".3 .9 .3 .5"/>')
        # 100 degrees round from where the tendon arrives, so that it stays wrapped over
        # the joint's whole range (1.4 rad), and just off the surface (a site inside a
        # wrapping geom disables the wrap).
        out.append(f'<site name="{name}_{side}_exit" pos="{c + 1.02 * radius * _SIN:.4g} 0 '
                   f'{-_SIDE[side] * 1.02 * radius * _COS:.4g}"/>')
    return out


#: The observer's radius correction that matches the sim plant's radius growth,
#: a / (2 rs) with a = 0.3 mm per turn, rs = 4 mm (1/rad; config/elbow.yaml says why).
KS_SLOPE = 0.005968

HERE = os.path.dirname(os.path.abspath(__file__))
MODEL_FILE = os.path.join(HERE, 'models', 'hand16.xml')
CONFIG_FILE = os.path.join(os.path.dirname(HERE), 'config', 'hand16.yaml')


def tendon_names() -> List[str]:
    """The 16 tendons (and actuators), finger by finger."""
    return [f'{f}_{j}_{k}' for f in FINGERS for j in ('mcp', 'pip')
            for k in ('flexor', 'extensor')]


def _rod(mass: float, length: float) -> str:
    i = mass * length ** 2 / 12.0
    return (f'<inertial pos="{length / 2:g} 0 0" mass="{mass:g}" '
            f'diaginertia="{mass * 1e-5:.3g} {i:.4g} {i:.4g}"/>')


def _finger(name: str, y: float) -> List[str]:
    lines = [f'    <body name="{name}_proximal" pos="0 {y:g} 0">',
             f'      <joint name="{name}_mcp" type="hinge" axis="0 1 0" range="0 1.4"/>',
             f'      {_rod(M_PROX, L_PROX)}']
    lines += [f'      {x}' for x in _pulley(f'{name}_mcp', R_MCP, 0.006)]
    lines += [f'      <geom type="capsule" fromto="0.01 0 0  {L_PROX - 0.008:g} 0 0" '
              'size="0.007"/>']
    for side, z in _SIDE.items():
        lines += [f'      <site name="{name}_pip_{side}_sheath" '
                  f'pos="{L_PROX * 0.6:g} 0 {z * R_PIP:g}"/>',
                  f'      <site name="{name}_pip_{side}_side" '
                  f'pos="{L_PROX:g} 0 {z * 2.5 * R_PIP:g}"/>']
    lines += [f'      <body name="{name}_distal" pos="{L_PROX:g} 0 0">',
              f'        <joint name="{name}_pip" type="hinge" axis="0 1 0" range="0 1.4"/>',
              f'        {_rod(M_DIST, L_DIST)}']
    lines += [f'        {x}' for x in _pulley(f'{name}_pip', R_PIP, 0.005)]
    lines += [f'        <geom type="capsule" fromto="0.008 0 0  {L_DIST:g} 0 0" '
              'size="0.006"/>', '      </body>', '    </body>']
    return lines


def hand_mjcf() -> str:
    """The MJCF text of the hand."""
    out = ['<!-- Generated by tendon_actuator_sim/hand_model.py: edit that, then run',
           '     python -m tendon_actuator_sim.hand_model. Four two-joint fingers, 16 '
           'tendons;',
           '     see the module docstring. SI units, radians. -->',
           '<mujoco model="hand16">',
           '  <compiler angle="radian" autolimits="true"/>',
           '  <option timestep="0.001" gravity="0 0 -9.81" integrator="implicitfast"/>',
           '  <default>',
           '    <geom contype="0" conaffinity="0" rgba=".8 .6 .4 1"/>',
           '    <site size="0.002" rgba=".9 .9 .9 1"/>',
           f'    <joint damping="{DAMPING:g}" solreflimit="0.002 1" '
           'solimplimit="0.95 0.99 0.001"/>',
           '    <tendon width="0.001" rgba=".9 .2 .2 1"/>',
           '  </default>',
           '  <worldbody>',
           '    <light pos="0 -1 1" dir="0 1 -1"/>',
           '    <geom name="palm" type="box" pos="-0.05 0.0375 0" size="0.045 0.05 0.012"/>']
    for k, f in enumerate(FINGERS):
        y = k * SPACING
        for side, z in _SIDE.items():
            for j in ('mcp', 'pip'):
                out.append(f'    <site name="{f}_{j}_{side}_origin" '
                           f'pos="-0.09 {y:g} {z * R_MCP:g}"/>')
            out.append(f'    <site name="{f}_mcp_{side}_side" '
                       f'pos="0 {y:g} {z * 2.5 * R_MCP:g}"/>')
        out += _finger(f, y)
    out += ['  </worldbody>', '  <tendon>']
    for f in FINGERS:
        for side in _SIDE:
            out += [f'    <spatial name="{f}_mcp_{side}">',
                    f'      <site site="{f}_mcp_{side}_origin"/>',
                    f'      <geom geom="{f}_mcp_{side}_pulley" sidesite="{f}_mcp_{side}_side"/>',
                    f'      <site site="{f}_mcp_{side}_exit"/>',
                    '    </spatial>']
        for side in _SIDE:
            out += [f'    <spatial name="{f}_pip_{side}">',
                    f'      <site site="{f}_pip_{side}_origin"/>',
                    f'      <geom geom="{f}_mcp_{side}_pulley" sidesite="{f}_mcp_{side}_side"/>',
                    f'      <site site="{f}_mcp_{side}_exit"/>',
                    f'      <site site="{f}_pip_{side}_sheath"/>',
                    f'      <geom geom="{f}_pip_{side}_pulley" sidesite="{f}_pip_{side}_side"/>',
                    f'      <site site="{f}_pip_{side}_exit"/>',
                    '    </spatial>']
    out += ['  </tendon>', '</mujoco>', '']
    return '\n'.join(out)


def hand_yaml() -> str:
    """The robot YAML of the hand: one actuator per tendon, of the same name."""
    names = tendon_names()
    lines = ['# The 16-tendon hand (tendon_actuator_sim/models/hand16.xml), generated by',
             '# tendon_actuator_sim/hand_model.py. One actuator per tendon, same name.',
             '#   ros2 run tendon_actuator sim --ros-args --params-file hand16.yaml',
             '/**:', '  ros__parameters:', '    actuators:']
    lines += [f'      - {n}' for n in names]
    lines += ['    control_rate: 1000.0', '    diagnostics_rate: 2.0',
              '    sim.model: hand16', '    sim.joint_state_rate: 100.0',
              f'    # ks_slope {KS_SLOPE} /rad: the sim plant\'s radius growth (0.3 mm per turn '
              'on 4 mm,', '    # a / (2 rs)), so that tendon_length follows the path; see '
              'config/elbow.yaml.']
    for k, n in enumerate(names):
        lines.append(f'    {n}: {{node_id: {k + 1}, state_rate: 200.0, '
                     f'max_tension: 150.0, ks_slope: {KS_SLOPE}, sim.tendon: {n}}}')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    """Write the model and its YAML (by default over the shipped ones)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--model', default=MODEL_FILE)
    parser.add_argument('--config', default=CONFIG_FILE)
    args = parser.parse_args(argv)
    with open(args.model, 'w') as f:
        f.write(hand_mjcf())
    with open(args.config, 'w') as f:
        f.write(hand_yaml())
    print(f'wrote {args.model} and {args.config}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
