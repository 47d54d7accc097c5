"""The Foxglove layout for cvt_sim bags and live runs, built with foxglove-sdk's layout classes.

Panels: spring torque against the command's reference and the setpoint; the
three shaft speeds; the flywheel's state of charge; the plant's mode over
time; the nodes' /diagnostics. ``python -m cvt_sim.viewing.layout`` writes
``foxglove_layout.json`` next to this module (the file shipped; a test checks
that it is what this builds). foxglove-sdk is a development dependency only:
the JSON file is all a user needs (Foxglove: Layouts, Import from file).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..model.modes import Mode

LAYOUT_FILE = Path(__file__).with_name("foxglove_layout.json")


def build() -> Any:
    import foxglove.layouts as fl

    def plot(title: str, *series: tuple[str, str], step: tuple[str, ...] = ()) -> Any:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=[
            fl.PlotSeries(value=path, label=label, enabled=True,
                          line_interpolation="step" if path in step else "linear")
            for path, label in series]))

    torque = plot("spring torque against setpoint [N*m]",
                  ("/cvt/state.spring_torque", "spring torque"),
                  ("/cvt/cycle.torque_reference", "command's reference"),
                  ("/cvt/torque_setpoint.data", "setpoint"),
                  step=("/cvt/cycle.torque_reference", "/cvt/torque_setpoint.data"))
    speeds = plot("shaft speeds [rad/s]",
                  ("/cvt/state.flywheel_speed", "flywheel"),
                  ("/cvt/state.spring_input_speed", "spring input"),
                  ("/cvt/state.output_speed", "output"))
    charge = plot("flywheel state of charge [-]", ("/cvt/state.flywheel_state_of_charge", "state of charge"))
    names = ", ".join(f"{int(m)} {m.name.lower().replace('_', ' ')}" for m in Mode)
    mode = fl.StateTransitionsPanel(title=f"mode ({names})",
                                    config=fl.StateTransitionsConfig(paths=[
                                        fl.StateTransitionsSeries(value="/cvt/state.mode", label="mode")]))
    diagnostics = fl.DiagnosticsSummaryPanel(title="diagnostics",
                                             config=fl.DiagnosticsSummaryConfig(topic_to_render="/diagnostics"))
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=2, content=torque),
            fl.SplitItem(proportion=1, content=speeds),
        ])),
        fl.SplitItem(proportion=1, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=charge), fl.SplitItem(content=mode), fl.SplitItem(content=diagnostics),
        ])),
    ]))


def render() -> str:
    """The layout as the JSON file holds it (indented, keys in the SDK's order)."""
    return json.dumps(json.loads(build().to_json()), indent=2) + "\n"


def main() -> None:
    LAYOUT_FILE.write_text(render())
    print(f"wrote {LAYOUT_FILE}")


if __name__ == "__main__":
    main()
