"""Bring up every actuator of a YAML file on the sim or the driver, and the recorder if asked.

For example `ros2 launch tendon_actuator tendon_actuator.launch.py backend:=driver
config:=/path/to/robot.yaml record:=true`; `emulate:=true` runs the driver on emulated
boards (its `can.emulate`, one emulated bus per configured bus), so
`backend:=driver config:=config/robot_32.yaml emulate:=true` needs no hardware. Without
`emulate:=...` the file's `can.emulate` (default false) holds: the argument never turns a
configuration meant for emulated boards onto real hardware.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare


def actuator_node(context):
    """The node over the chosen backend; `emulate`, when given, after the file (it wins)."""
    parameters = [LaunchConfiguration('config')]
    emulate = LaunchConfiguration('emulate').perform(context)
    if emulate:
        parameters.append({'can.emulate': ParameterValue(emulate == 'true', value_type=bool)})
    return [Node(package='tendon_actuator', executable=LaunchConfiguration('backend'),
                 name='tendon_actuator', parameters=parameters, output='screen',
                 emulate_tty=True)]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument(
            'backend', default_value='sim', choices=['sim', 'driver'],
            description='sim: the plant model; driver: the actuators over CAN'),
        DeclareLaunchArgument(
            'config', description='YAML file naming the actuators and their parameters',
            default_value=PathJoinSubstitution(
                [FindPackageShare('tendon_actuator'), 'config', 'two_actuators.yaml'])),
        DeclareLaunchArgument(
            'emulate', default_value='', choices=['', 'true', 'false'],
            description="driver: emulate the boards, a process per bus (can.emulate; "
                        "not given: as the file says); the sim ignores it"),
        DeclareLaunchArgument(
            'record', default_value='false',
            description='also record every actuator topic and /diagnostics to a bag'),
        OpaqueFunction(function=actuator_node),
        Node(package='tendon_actuator', executable='recorder', name='tendon_actuator_recorder',
             condition=IfCondition(LaunchConfiguration('record')), output='screen'),
    ])
