"""``ibvs ros2``: re-executes itself under .venv-ros2's Python, where rclpy lives (services.ros2.bridge)."""

from __future__ import annotations

import os

import click

from services.ros2 import env


@click.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True,
                                 "help_option_names": ["-h", "--help"]})
@click.option("--robot", envvar="IBVS_ROBOT", default="uav", show_default=True, help="robot namespace")
@click.option("--endpoint", envvar="IBVS_ENDPOINT", default=None, help="zenoh router endpoint")
@click.option("--network", is_flag=True, help=(
    "let ROS 2 discover peers on the network (default: this host only, with a Fast DDS profile on "
    "127.0.0.1 + shared memory and without ROS_LOCALHOST_ONLY; see docs/ros2.md)"))
@click.option("--compressed", type=click.Choice(["jpeg", "png"]), default=None,
              help="also publish /<robot>/camera/image_raw/compressed (sensor_msgs/CompressedImage)")
@click.option("--quality", type=int, default=None,
              help="its JPEG quality 1-100 (default 80) or PNG level 0-9 (default 3)")
@click.option("--log-level", default="INFO", show_default=True)
def command(robot: str, endpoint: str | None, network: bool, compressed: str | None, quality: int | None,
            log_level: str) -> None:
    """Bridge a robot namespace to ROS 2: topics under /<robot>/..., the servo action, parameters.

    Runs under .venv-ros2 (`make ros2`) with Fast DDS; ROS_DOMAIN_ID is taken from the environment.
    """
    try:
        py = env.python()
    except env.Ros2Missing as exc:
        raise click.ClickException(str(exc)) from None
    args = [str(py), "-m", "services.ros2.bridge", "--robot", robot, "--log-level", log_level]
    if endpoint:
        args += ["--endpoint", endpoint]
    if compressed:
        args += ["--compressed", compressed]
    if quality is not None:
        args += ["--quality", str(quality)]
    os.execve(str(py), args, env.ros_env(loopback=not network))


@click.command(context_settings={"ignore_unknown_options": True, "help_option_names": []})
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def robot_command(args: tuple[str, ...]) -> None:
    """A ROS 2 drone as the robot (`ibvs up --driver ros2`): `ibvs ros2-robot --help` for the options.

    Runs `python -m services.ros2.robot ARGS` under .venv-ros2, loopback-only unless --network.
    """
    try:
        py = env.python()
    except env.Ros2Missing as exc:
        raise click.ClickException(str(exc)) from None
    rest = [a for a in args if a != "--network"]
    os.execve(str(py), [str(py), "-m", "services.ros2.robot", *rest],
              env.ros_env(loopback="--network" not in args))
