"""`ros2 run tendon_actuator driver`: the actuator node over CAN (python-can).

With `-p can.emulate:=true` the boards are emulated, backed by the plant model, so the
whole driver runs end to end without hardware: the boards of each configured bus in a
process of their own (`canbus.emulator_process`), linked to the node by a Unix socket
pair, so they keep their 1 kHz tick whatever the node's callbacks cost, and go with it.

Several buses: ``can.buses: [arm, hand]``, ``can.<bus>.interface`` / ``.channel`` /
``.bitrate`` for each, ``<actuator>.bus`` for each actuator (see `canbus.parameters`).
"""

from __future__ import annotations

from typing import List, Sequence

from rcl_interfaces.msg import IntegerRange
from rclpy.parameter import Parameter

from .canbus import can_backend
from .canbus import parameters as can_parameters
from .runtime.node import make_main, parameter_descriptor


class CanBackendFactory:
    """Declares the CAN parameters and builds a CanBackend from them."""

    kind = 'can'

    def __init__(self) -> None:
        self.buses: List[str] = []

    def declare_parameters(self, node, names: List[str]) -> None:
        for spec in can_parameters.BUS_PARAMETERS:
            self._declare(node, spec.name, spec)
        # The named buses come first: their own parameters are declared from the list.
        # Unset, it holds [] (readable: `ros2 param dump` gets every listed name at once).
        declared = node.declare_list(
            can_parameters.BUSES_PARAMETER, Parameter.Type.STRING_ARRAY,
            parameter_descriptor(can_parameters.BUSES_DESCRIPTION, read_only=True))
        self.buses = can_parameters.check_bus_names(list(declared.value))
        for bus in self.buses:
            for spec in can_parameters.BUS_KEYS:
                self._declare(node, f'can.{bus}.{spec.name}', spec)
        for name in names:
            for spec in can_parameters.ACTUATOR_PARAMETERS:
                self._declare(node, f'{name}.{spec.name}', spec)
        # What configure would refuse (two boards with one node id), refused now: exit 2.
        can_parameters.check_parameters(names, lambda n: node.get_parameter(n).value,
                                        self.buses)

    @staticmethod
    def enables_on_activate(given) -> bool:
        """The default of ``enable_on_activate``: only with emulated boards, never on hardware.

        A drive restarted (after a crash, a SIGKILL, a power cut of the host) must not pull
        again on its own: with enable on activate, a command stream still running drove
        the actuator back to 150 N within 3 s of the restart. As on an industrial drive,
        the operator enables. Emulated boards move no motor: they keep the sim's default.
        `given`: the parameter overrides (name -> value).
        """
        return given.get('can.emulate') is True

    @staticmethod
    def parameter_names(names: List[str], buses: Sequence[str] = ()) -> List[str]:
        """Every parameter this factory declares for actuators `names` on named `buses`.

        `buses`: the names ``can.buses`` lists, each with its ``can.<bus>.*`` keys.
        """
        return [s.name for s in can_parameters.BUS_PARAMETERS] + [
            can_parameters.BUSES_PARAMETER] + can_parameters.bus_parameter_names(buses) + [
            f'{n}.{s.name}' for n in names for s in can_parameters.ACTUATOR_PARAMETERS]

    @staticmethod
    def foreign_namespaces(names: List[str]) -> List[str]:
        """The sim's namespaces: one YAML file drives both, so the driver ignores them.

        By namespace, not by name: the sim builds on the driver, never the reverse, so
        the driver does not know the sim's parameters (the sim checks its own). The sim
        knows the driver's by name (`parameter_names`), so there a misspelt ``can.*`` key
        is refused as here.
        """
        return ['sim.'] + [f'{n}.sim.' for n in names]

    @staticmethod
    def _declare(node, full_name: str, spec) -> None:
        is_int = isinstance(spec.default, int) and not isinstance(spec.default, bool)
        d = parameter_descriptor(spec.description, None if is_int else spec.low,
                                 None if is_int else spec.high, read_only=True)
        if is_int and spec.low is not None:
            d.integer_range = [IntegerRange(from_value=int(spec.low),
                                            to_value=int(spec.high), step=1)]
        node.declare_parameter(full_name, spec.default, d)

    def create(self, node, names: List[str]) -> can_backend.Backend:
        return can_parameters.from_parameters(names, lambda n: node.get_parameter(n).value,
                                              buses=self.buses, emulator_process=True)


main = make_main(CanBackendFactory)

if __name__ == '__main__':
    raise SystemExit(main())
