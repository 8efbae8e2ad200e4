"""speak: say an instruction in an espeak-ng voice, onto /speech_cmd or into a file.

How a person tries the cell without a microphone:

    speak "please pick up my cup" --voice en-gb+m3:p45:s160          # publish on /speech_cmd
    speak "push the red block" --accent en-us --variant f2 --out cmd.wav
    speak "lift the blue block" --out - | audio_capture --ros-args -p source:=stdin

Voices are configurations of the voice bank (vlas_speech.voices). ROS arguments
(`--ros-args -r /speech_cmd:=/other`) pass through.
"""

from __future__ import annotations

import argparse
import sys
import time

from vlas_speech.voices import Voice, VoiceError, synthesize


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="speak", description=__doc__.split("\n")[0])
    p.add_argument("text", help="what to say")
    p.add_argument("--voice", help="voice key accent+variant:pPITCH:sSPEED (overrides the rest)")
    p.add_argument("--accent", default="en-us")
    p.add_argument("--variant", default="m3")
    p.add_argument("--pitch", type=int, default=50, help="espeak-ng pitch 0..99")
    p.add_argument("--speed", type=int, default=160, help="words per minute")
    p.add_argument("--out", help="write the WAV here ('-' for stdout) instead of publishing")
    p.add_argument("--wait", type=float, default=5.0, help="seconds to wait for a subscriber")
    return p


def publish(data: bytes, wait_s: float, ros_args: list[str]) -> bool:
    """Publish one clip on /speech_cmd; True if a subscriber was there to take it."""
    import rclpy
    from std_msgs.msg import UInt8MultiArray
    from vlas_common.qos import SPEECH_QOS

    from vlas_common import topics

    rclpy.init(args=ros_args)
    node = rclpy.create_node("speak")
    try:
        pub = node.create_publisher(UInt8MultiArray, topics.SPEECH_CMD.name, SPEECH_QOS)
        deadline = time.monotonic() + wait_s
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        seen = pub.get_subscription_count() > 0
        pub.publish(UInt8MultiArray(data=data))
        end = time.monotonic() + 1.0  # let reliable delivery finish before we leave
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        return seen
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    from rclpy.utilities import remove_ros_args

    args = build_parser().parse_args(remove_ros_args(argv)[1:])
    try:
        voice = (
            Voice.from_key(args.voice)
            if args.voice
            else Voice(args.accent, args.variant, args.pitch, args.speed)
        )
        data = synthesize(args.text, voice)
    except (VoiceError, RuntimeError) as exc:
        print(f"speak: error: {exc}", file=sys.stderr)
        return 1
    if args.out == "-":
        sys.stdout.buffer.write(data)
        sys.stdout.buffer.flush()
    elif args.out:
        with open(args.out, "wb") as f:
            f.write(data)
        print(f"wrote {args.out} ({voice.key}, {len(data)} bytes)", file=sys.stderr)
    elif not publish(data, args.wait, argv):
        print("speak: published, but no subscriber on /speech_cmd was seen", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
