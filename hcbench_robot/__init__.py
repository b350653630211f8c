"""The robot side of the wire contract: what a robot (or its simulation) runs.

``client`` (:class:`~hcbench_robot.client.RobotClient`: one robot on the bus), ``sim`` (a
kinematic carton-task simulation and the simulated robot driving it) and ``cli`` (the
``hcbench-robot sim`` command, also run as ``hcbench robot-sim``). It imports the wire contract
(``hcbench_wire``) and the metrics (``analysis``), never the server (``app``): a robot
integrator installs hcbench without pulling in its web and database stack.
"""
