"""The console's export buttons: the newest teleoperation recording downloaded as a LeRobot dataset zip, and
beside it the newest recording of any kind as a ROS 2 bag zip."""

from __future__ import annotations

import io
import json
import zipfile
from types import SimpleNamespace

from app.console.panel import Panel
from app.console.protocol import Command, Download
from tests.recording.bundles import ensure_bundle
from tests.recording.test_recordings import run, stream


class Client:
    """What the panel uses of a Viser client when it sends a download."""

    def __init__(self) -> None:
        self.files: list[tuple[str, bytes]] = []

    def send_file_download(self, filename: str, content: bytes) -> None:
        self.files.append((filename, content))


def test_export_button_downloads_the_newest_recording_as_a_dataset(tmp_path):
    """The click (a command with the browser's id) -> the archive built on the service's side -> a `Download` for
    that browser, handed to it by the scene's panel."""
    from tests.live import run_server, server_settings

    ensure_bundle(tmp_path / "models")
    with run_server(server_settings(tmp_path, viser=True, viser_port=0)) as live:
        actions = live.app.state.console.actions
        actions.downloads.clear()
        actions.run(Command("export", {}, client_id=7))  # nothing recorded yet: an error notice, no download
        assert list(actions.downloads) == [] and actions.notifications[-1].color == "red"
        actions.run(Command("toggle_recording", {"name": "to-export"}))
        rec_id = actions.recording_id
        run(stream(live.operator_url, 120, service=live.service))
        actions.run(Command("toggle_recording", {"name": "to-export"}))
        actions.run(Command("export", {}, client_id=7))
        downloads = list(actions.downloads)
    [download] = downloads
    assert isinstance(download, Download) and download.client_id == 7
    client = Client()

    server = SimpleNamespace(get_clients=lambda: {7: client, 8: Client()})  # the scene's Viser server, its browsers
    Panel.download(SimpleNamespace(server=server), download)  # the scene's panel hands it to browser 7 alone
    [(filename, data)] = client.files
    assert filename == f"{rec_id}-lerobot.zip"
    zf = zipfile.ZipFile(io.BytesIO(data))
    info = json.loads(zf.read(f"{rec_id}-lerobot/meta/info.json"))
    assert info["total_episodes"] == 1 and info["robot_type"] == "gen3" and info["embody"]["recordings"] == [rec_id]
    assert 30 <= info["total_frames"] <= 37  # 120 frames at 100 Hz, at 30 fps


class Handle:
    """What the panel uses of a Viser widget: a value, click and update callbacks, a context for folders."""

    def __init__(self, label: str, value=None) -> None:
        self.label, self.value, self.clicks = label, value, []

    def on_click(self, fn):
        self.clicks.append(fn)
        return fn

    def on_update(self, fn):
        return fn

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None


class Gui:
    """A stand-in for `server.gui` that keeps every widget by its label."""

    def __init__(self) -> None:
        self.widgets: dict[str, Handle] = {}

    def configure_theme(self, **_) -> None:
        return None

    def __getattr__(self, name: str):
        def add(label="", *args, **kwargs):
            handle = Handle(str(label), kwargs.get("initial_value", args[0] if args else None))
            self.widgets[handle.label] = handle
            return handle
        return add


def test_the_panels_bag_button_sits_beside_the_lerobot_one_and_asks_for_a_bag():
    sent: list[Command] = []
    gui = Gui()
    Panel(SimpleNamespace(gui=gui), sent.append)
    labels = list(gui.widgets)
    lerobot, bag = "Export newest as LeRobot dataset", "Export newest as ROS 2 bag"
    assert labels.index(bag) == labels.index(lerobot) + 1
    event = SimpleNamespace(client=SimpleNamespace(client_id=7))
    for label in (lerobot, bag):
        (click,) = gui.widgets[label].clicks
        click(event)
    assert sent == [Command("export", {}, 7), Command("export", {"format": "ros2bag"}, 7)]


def test_the_bag_export_downloads_the_newest_recording_of_any_kind_as_a_bag(rec_server, tmp_path):
    """A calibration recording (no LeRobot episode) becomes a bag for the browser that clicked."""
    from rosbags.rosbag2 import Reader

    from app.console.panel_actions import PanelActions

    actions = PanelActions(rec_server.service)
    actions.run(Command("export", {"format": "ros2bag"}, client_id=7))  # nothing recorded yet
    assert list(actions.downloads) == [] and actions.notifications[-1].color == "red"
    assert "no stopped recording" in actions.notifications[-1].body
    actions.run(Command("toggle_recording", {"name": "calib", "kind": "calibration"}))
    rec_id = actions.recording_id
    run(stream(rec_server.operator_url, 50))
    actions.run(Command("toggle_recording", {}))
    actions.run(Command("export", {}, client_id=7))  # LeRobot takes no calibration recording
    assert list(actions.downloads) == [] and actions.notifications[-1].color == "red"
    actions.run(Command("export", {"format": "parquet"}, client_id=7))
    assert "unknown" in actions.notifications[-1].body and not actions.downloads
    actions.run(Command("export", {"format": "ros2bag"}, client_id=7))
    [download] = list(actions.downloads)
    assert download.client_id == 7 and download.filename == f"{rec_id}-ros2bag.zip"
    zipfile.ZipFile(io.BytesIO(download.data)).extractall(tmp_path)
    with Reader(tmp_path / f"{rec_id}-ros2bag") as reader:
        counts = {topic: info.msgcount for topic, info in reader.topics.items()}
    summary = rec_server.service.recordings.store.summary(rec_id)
    assert counts["/joint_states"] == counts["/tf"] == summary["messages"]["/robot/target"] > 0
    assert counts["/operator/joint_states"] == summary["messages"]["/operator/frame"]
