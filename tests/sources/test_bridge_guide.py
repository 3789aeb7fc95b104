"""The example client in docs/bridge_guide.md runs as printed, against a server speaking the protocol."""

from __future__ import annotations

import asyncio
import re

from app.core.paths import ROOT

GUIDE = ROOT / "docs" / "bridge_guide.md"


def test_guide_example_client_sends_valid_frames(operator_server, capsys):
    code = re.search(r"```python\n(.*?)```", GUIDE.read_text(), re.S).group(1)
    namespace: dict = {}
    exec(compile(code, str(GUIDE), "exec"), namespace)  # noqa: S102 - our own documentation
    namespace["URL"] = operator_server.url
    names = namespace["ANGLE_NAMES"]
    samples = [{n: float(i + k) for k, n in enumerate(names)} for i in range(5)]
    samples[3]["jRightElbow_z"] = 500.0  # the server refuses it; the example prints the refusal

    async def read_sample():
        await asyncio.sleep(0.01)
        return samples.pop(0) if samples else None

    async def go():
        await namespace["bridge"](read_sample)

    asyncio.run(go())
    frames = [f for _, f in operator_server.frames]
    assert [f["seq"] for f in frames] == [0, 1, 2, 4]
    assert frames[0]["angles"] == [float(k) for k in range(12)]
    assert operator_server.hellos[0]["name"] == "my-imu-bridge"
    assert "refused: 3" in capsys.readouterr().out
