"""Events are published on the event loop's thread, whichever thread emits them."""

import asyncio
import threading

from app.core.config import Settings
from app.teleop.build import build_service
from tests.waiting import async_wait_until


def test_an_event_emitted_from_a_worker_thread_is_published_on_the_loop_thread(tmp_path):
    service = build_service(Settings(models_dir=tmp_path / "models", recordings_dir=tmp_path / "recordings",
                                     viser=False))
    published: list[tuple[int, str]] = []

    def publish(text: str) -> None:
        published.append((threading.get_ident(), text))

    service.hub.publish = publish  # type: ignore[method-assign]

    async def main() -> int:
        await service.start()
        try:
            worker = threading.Thread(target=service.emit, args=("training", "from a worker"))
            worker.start()
            worker.join()
            await async_wait_until(lambda: published, what="the worker's event published")
            service.emit("training", "from the loop")
            return threading.get_ident()
        finally:
            await service.stop()

    loop_thread = asyncio.run(main())
    texts = [t for _, t in published if '"training"' in t]
    assert len(texts) == 2, published
    assert all(ident == loop_thread for ident, t in published if '"training"' in t)
