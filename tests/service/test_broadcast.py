"""Fan-out pieces: a client queue keeps only the newest frame; the frame hub serialises once per frame."""

from __future__ import annotations

import asyncio
import json

from server.runs.broadcast import ClientQueue
from server.runs.frames import FrameHub


def test_client_queue_keeps_only_the_newest_frame() -> None:
    async def scenario() -> tuple[list[str | None], int]:
        q = ClientQueue()
        for k in range(5):
            q.put_latest(f"frame{k}")
        got = [await q.get()]
        q.put_latest("frame5")
        q.end("finished")
        got += [await q.get(), await q.get()]
        return got, q.dropped

    got, dropped = asyncio.run(scenario())
    assert got == ["frame4", "frame5", None] and dropped == 4


def test_hub_serialises_once_and_survives_a_failing_subscriber() -> None:
    hub = FrameHub()
    texts: list[str] = []
    dicts: list[dict[str, object]] = []
    ends: list[str] = []

    def bad(frame: object) -> None:
        raise RuntimeError("boom")

    hub.subscribe(bad)
    unsubscribe = hub.subscribe(texts.append, text=True, on_end=ends.append)
    hub.subscribe(texts.append, text=True)
    hub.subscribe(dicts.append)
    hub.publish({"type": "frame", "t_s": 1.0})
    assert texts[0] is texts[1] and json.loads(texts[0]) == {"type": "frame", "t_s": 1.0}
    assert dicts == [{"type": "frame", "t_s": 1.0}] and hub.latest == dicts[0]
    unsubscribe()
    hub.publish({"type": "frame", "t_s": 2.0})
    assert len(texts) == 3
    hub.end("stopped")
    late: list[str] = []
    hub.subscribe(lambda f: None, on_end=late.append)
    assert ends == [] and late == ["stopped"]
