"""audio_capture: utterances onto /speech_cmd, one whole encoded audio file per message.

Sources (parameter `source`):
- mic: sounddevice input at 16 kHz mono, cut into utterances by webrtcvad (pre-roll,
  hangover, min/max utterance length);
- file: the files in `path` (comma-separated), each one clip, or cut by VAD with `segment`;
- dir: every audio file of the directory `path`, sorted by name (with `watch`, new files too);
- stdin: one audio file from stdin; stdin_raw: 16 kHz s16le PCM from stdin, cut by VAD.
File, dir and stdin sources wait up to `wait_for_subscribers_s` for a subscriber, publish
every `interval_s`, and exit when done (unless `watch`).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from rclpy.node import Node
from std_msgs.msg import UInt8MultiArray
from vlas_common.params import declare_params, param
from vlas_common.qos import SPEECH_QOS
from vlas_common.ros import StatusPublisher, run_node

from vlas_common import topics
from vlas_speech import sources
from vlas_speech.frontend import AudioDecodeError, clip_id, encode_wav
from vlas_speech.vad import Segmenter, SegmenterConfig

SOURCES = ("mic", "file", "dir", "stdin", "stdin_raw")


@dataclass(frozen=True)
class CaptureParams:
    source: str = param("mic", "mic, file, dir, stdin or stdin_raw")
    path: str = param("", "file source: comma-separated files; dir source: the directory")
    device: str = param("", "mic source: PortAudio device index or name; empty: default input")
    segment: bool = param(False, "file source: cut each file into utterances with VAD")
    watch: bool = param(False, "dir source: keep publishing files that appear later")
    interval_s: float = param(0.5, "file/dir/stdin sources: pause between published clips")
    wait_for_subscribers_s: float = param(5.0, "file/dir/stdin: wait this long for a subscriber")
    vad_aggressiveness: int = param(3, "webrtcvad mode 0 (lenient) .. 3 (strict)")
    pre_roll_s: float = param(0.3, "audio kept from before the speech onset")
    hangover_s: float = param(0.6, "non-speech that ends an utterance")
    min_utterance_s: float = param(0.4, "shorter utterances are dropped")
    max_utterance_s: float = param(15.0, "longer utterances are cut")


class AudioCaptureNode(Node):
    def __init__(self):
        super().__init__("audio_capture")
        p = self.params = declare_params(self, CaptureParams)
        if p.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {p.source!r}")
        self.status = StatusPublisher(self)
        self.pub = self.create_publisher(
            topics.SPEECH_CMD.msg_class(), topics.SPEECH_CMD.name, SPEECH_QOS
        )
        self.mic = None
        self.done = threading.Event()
        self._sent: set[str] = set()
        if p.source == "mic":
            self.segmenter = self._segmenter()
            self.mic = sources.Microphone(p.device)
            self.create_timer(0.05, self.on_mic)
            self.status("listening", device=p.device or "default")
        else:
            self._clips = self._file_clips()
            self._waited = 0.0
            self.create_timer(p.interval_s, self.on_tick)

    def _segmenter(self) -> Segmenter:
        p = self.params
        return Segmenter(
            SegmenterConfig(
                aggressiveness=p.vad_aggressiveness,
                pre_roll_s=p.pre_roll_s,
                hangover_s=p.hangover_s,
                min_utterance_s=p.min_utterance_s,
                max_utterance_s=p.max_utterance_s,
            )
        )

    def _file_clips(self) -> Iterator[tuple[str, bytes]]:
        p = self.params
        if p.source == "stdin":
            yield "stdin", sources.stdin_clip()
        elif p.source == "stdin_raw":
            for data in sources.segment_stream(sources.raw_stdin_chunks(), self._segmenter()):
                yield "stdin", data
        elif p.source == "file":
            for f in [x.strip() for x in p.path.split(",") if x.strip()]:
                segmenter = self._segmenter() if p.segment else None
                for data in sources.file_clips([f], segmenter):
                    yield f, data
        else:
            while True:
                for f in sources.directory_files(p.path):
                    if str(f) not in self._sent:
                        self._sent.add(str(f))
                        yield str(f), f.read_bytes()
                if not p.watch:
                    return
                yield "", b""  # nothing new yet: look again next tick

    def publish(self, data: bytes, origin: str) -> None:
        self.pub.publish(UInt8MultiArray(data=data))
        self.status("utterance", clip_id=clip_id(data), bytes=len(data), origin=origin)

    def finish(self, event: str, level: str = "info", **details) -> None:
        """File-type source done: report, let reliable delivery drain, then stop spinning."""
        self.status(event, level, source=self.params.source, **details)
        self.done.set()
        self.create_timer(1.0, lambda: self.context.try_shutdown())

    def on_tick(self) -> None:
        if self.done.is_set():
            return
        if (
            self.pub.get_subscription_count() == 0
            and self._waited < self.params.wait_for_subscribers_s
        ):
            self._waited += self.params.interval_s
            return
        try:
            origin, data = next(self._clips)
        except StopIteration:
            self.finish("source_done")
            return
        except (OSError, AudioDecodeError) as exc:
            self.finish("source_error", "error", message=str(exc))
            return
        if data:
            self.publish(data, origin or Path(self.params.path).name)

    def on_mic(self) -> None:
        for chunk in self.mic.drain():
            for utt in self.segmenter.feed(chunk):
                self.publish(encode_wav(utt.samples), f"mic:{utt.end_reason}")

    def close(self) -> None:
        if self.mic is not None:
            self.mic.close()


def main(args=None):
    run_node(AudioCaptureNode, args)


if __name__ == "__main__":
    main()
