# audio_capture parameters (vlas_speech.audio_capture_node documents each one).
audio_capture:
  ros__parameters:
    source: mic             # mic, file, dir, stdin or stdin_raw
    path: ""                # file: comma-separated files; dir: the directory
    device: ""              # PortAudio input device index or name; '' = the default
    segment: false          # file source: cut each file into utterances with VAD
    watch: false            # dir source: keep publishing files that appear later
    interval_s: 0.5
    wait_for_subscribers_s: 5.0
    vad_aggressiveness: 3   # webrtcvad 0 (lenient) .. 3 (strict)
    pre_roll_s: 0.3
    hangover_s: 0.6
    min_utterance_s: 0.4
    max_utterance_s: 15.0
