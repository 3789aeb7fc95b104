"""The console's export button: the newest teleoperation recording, downloaded as a LeRobot dataset zip."""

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
