"""The Foxglove layout for a robot, built with Foxglove's SDK (``foxglove.layouts``).

Tab "Flight": the camera picture with the detected and the desired tag outlines, the 3D scene
(world, tags, robot, camera frustum) following the body, and the thesis' Figure 6.1 panels:
(a) feature errors, (b) error norm, (c) commanded velocities (body), (d) camera position
(world), (e) achieved velocities (world), (f) roll/pitch/yaw (a user script from the IMU
quaternion). Tab "Control": the controller's parameters and the goal / cancel / reset services.

Plots use the log time, which in recordings and on the live server is sim time.
``docs/foxglove-layout.json`` is :func:`layout_json` for robot ``uav``; ``ibvs foxglove
--write-layout FILE`` writes it for another robot.
"""

from __future__ import annotations

import json

import foxglove.layouts as fl

from services.foxglove.convert import ANNOTATIONS, BODY_FRAME, CALIBRATION, IMAGE_SUFFIX, SCENE, WORLD_FRAME

ATTITUDE_TOPIC = "/ibvs/attitude_rpy"  # output of the user script (Foxglove-side only)

_RPY_SCRIPT = """\
// Roll, pitch, yaw (deg, ZYX) of the body from the IMU quaternion (x, y, z, w): Figure 6.1 (f).
export const inputs = ["{imu}"];
export const output = "{out}";

type Q = {{ x: number; y: number; z: number; w: number }};
type Output = {{ roll_deg: number; pitch_deg: number; yaw_deg: number }};

export default function script(event: {{ message: {{ orientation: Q }} }}): Output {{
  const {{ x, y, z, w }} = event.message.orientation;
  const d = 180 / Math.PI;
  return {{
    roll_deg: Math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)) * d,
    pitch_deg: Math.asin(Math.max(-1, Math.min(1, 2 * (w * y - z * x)))) * d,
    yaw_deg: Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) * d,
  }};
}}
"""


def _plot(title: str, paths: list[tuple[str, str]], y_label: str) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=p, label=label, enabled=True, timestamp_method="receiveTime")
               for p, label in paths],
        show_legend=True, legend_display="floating", is_synced=True, x_axis_val="timestamp",
        y_axis_label=y_label))


def _feature_error_series(fb: str, features: str) -> tuple[list[tuple[str, str]], str]:
    """Plot (a)'s series: e of each feature of the set (names and units from its registration)."""
    from services.controller.featureset import feature_set

    fs = feature_set(features)
    series = [(f"{fb}.error.{n}", f"e_{n}" + (f" ({u})" if u not in ("m", "1") else ""))
              for n, u in zip(fs.names, fs.units, strict=True)]
    return series, ", ".join(dict.fromkeys("normalized" if u == "1" else u for u in fs.units))


def build_layout(ns: str, features: str = "moments") -> fl.Layout:
    """The layout for the channels under ``ns`` (``ibvs/<robot>``); plot (a) shows the errors of
    the feature set ``features`` (the goals' ``Goal.features``)."""
    t = lambda suffix: f"{ns}/{suffix}"  # noqa: E731
    fb, cmd, st = t("servo/feedback"), t("cmd_vel"), t("state")
    image = fl.ImagePanel(title="camera (detections green, goal orange)", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(
            image_topic=t(IMAGE_SUFFIX), calibration_topic=t(CALIBRATION),
            annotations={t(ANNOTATIONS): fl.ImageAnnotationSettings(visible=True)})))
    three_d = fl.ThreeDeePanel(title="3D: world, tags, robot", config=fl.ThreeDeeConfig(
        follow_tf=BODY_FRAME, fixed_frame=WORLD_FRAME,
        topics={t(SCENE): fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                t(CALIBRATION): fl.BaseRendererCameraTopicSettings(visible=True, distance=0.5),
                t(IMAGE_SUFFIX): fl.BaseRendererImageTopicSettings(visible=True)}))
    plots = [
        _plot(f"(a) feature errors e = s - s* ({features})", *_feature_error_series(fb, features)),
        _plot("(b) error norm", [(f"{fb}.error_norm", "|e| (m)")], "m"),
        _plot("(c) commanded velocity (body FLU)", [(f"{cmd}.linear.{a}", f"v_{a}") for a in "xyz"]
              + [(f"{cmd}.angular.z", "w_z (rad/s)")], "m/s, rad/s"),
        _plot("(d) camera position (world)", [(f"{st}.camera.position.{a}", a) for a in "xyz"], "m"),
        _plot("(e) achieved velocity (world, ground truth)", [(f"{st}.linear_velocity.{a}", f"v_{a}")
                                                              for a in "xyz"], "m/s"),
        _plot("(f) attitude", [(f"{ATTITUDE_TOPIC}.{a}_deg", a) for a in ("roll", "pitch", "yaw")], "deg"),
    ]
    plot_grid = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=fl.SplitContainer(direction="row", items=[
            fl.SplitItem(content=plots[i]), fl.SplitItem(content=plots[i + 1])])) for i in (0, 2, 4)])
    flight = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=image), fl.SplitItem(content=three_d)])),
        fl.SplitItem(proportion=1.4, content=plot_grid)])
    goal_payload = json.dumps({"tag_id": 0, "depth": 1.0, "x": 0.0, "y": 0.0, "yaw": 0.0}, indent=1)
    control = fl.SplitContainer(direction="row", items=[
        fl.SplitItem(content=fl.ParametersPanel(title="controller parameters (servo/params)")),
        fl.SplitItem(content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=fl.ServiceCallPanel(title="send a goal", config=fl.ServiceCallConfig(
                service_name=t("servo/goal"), request_payload=goal_payload, button_text="send goal"))),
            fl.SplitItem(content=fl.ServiceCallPanel(title="cancel", config=fl.ServiceCallConfig(
                service_name=t("servo/cancel"), request_payload="{}", button_text="cancel goal",
                button_color="#c0392b"))),
            fl.SplitItem(content=fl.ServiceCallPanel(title="reset the robot", config=fl.ServiceCallConfig(
                service_name=t("sim/reset"), request_payload=json.dumps(
                    {"x": -0.9, "y": -0.5, "z": 2.0, "yaw": 0.314}, indent=1), button_text="reset"))),
        ])),
    ])
    rpy = fl.UserScript(name="attitude (roll, pitch, yaw)",
                        source_code=_RPY_SCRIPT.format(imu=t("imu"), out=ATTITUDE_TOPIC))
    return fl.Layout(
        content=fl.TabContainer(tabs=[fl.TabItem(title="Flight", content=flight),
                                      fl.TabItem(title="Control", content=control)]),
        user_scripts={"attitude": rpy})


def layout_json(ns: str, features: str = "moments") -> str:
    """The layout as a file (indented, stable: docs/foxglove-layout.json is compared to it)."""
    return json.dumps(json.loads(build_layout(ns, features).to_json()), indent=2) + "\n"


if __name__ == "__main__":
    import sys

    sys.stdout.write(layout_json(sys.argv[1] if len(sys.argv) > 1 else "ibvs/uav"))
