"""`ros2 run tendon_actuator sim`: the actuator node over the plant model."""

from tendon_actuator_driver.runtime.node import make_main

from .sim_backend import SimBackendFactory

main = make_main(SimBackendFactory)

if __name__ == '__main__':
    raise SystemExit(main())
