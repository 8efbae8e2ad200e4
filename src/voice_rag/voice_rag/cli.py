"""voice_profiles: manage the profile store from a shell.

    voice_profiles enroll alice a.wav b.wav          # from audio files
    voice_profiles enroll bob --voice en-gb+m3:p45:s160 --n 8   # synthesized with espeak-ng
    voice_profiles own alice "blue cup"              # "my cup is the blue cup."
    voice_profiles prefer alice place left           # "i like things put on the left."
    voice_profiles note alice "i am left handed"
    voice_profiles forget alice ownership cup | preference place | note "..." | all
    voice_profiles list | show alice | identify clip.wav | delete alice
    voice_profiles export profiles.json | import profiles.json [--replace]

Each enrollment clip is committed on its own, so an interrupted enrollment keeps the clips
already reported as enrolled. --db defaults to ~/.vlas/voice_profiles.db (the node's default).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from voice_rag.knowledge import Ownership, Preference, render_knowledge
from voice_rag.store import DEFAULT_DB, ProfileStore, StoreError, dumps


def _rag(store: ProfileStore, args):
    from voice_rag.scoring import DEFAULT_MODEL, ScoringModel
    from voice_rag.service import VoiceRag

    model = ScoringModel.load(args.model or DEFAULT_MODEL)
    if args.threshold is not None:
        model = model.with_threshold(args.threshold)
    return VoiceRag(store, model)


def cmd_enroll(store: ProfileStore, args) -> int:
    from vlas_speech.voices import ENROLLMENT_SENTENCES, Voice, synthesize

    rag = _rag(store, args)
    if args.voice:
        voice = Voice.from_key(args.voice)
        texts = [ENROLLMENT_SENTENCES[i % len(ENROLLMENT_SENTENCES)] for i in range(args.n)]
        clips = ((f"{voice.key}: {t}", synthesize(t, voice)) for t in texts)
    else:
        if not args.files:
            raise StoreError("enroll needs audio files or --voice")
        clips = ((str(f), Path(f).read_bytes()) for f in args.files)
    for label, data in clips:
        n = rag.enroll(args.name, [data])
        print(f"enrolled {args.name}: {label} (clips {n})", flush=True)
    return 0


def cmd_list(store: ProfileStore, args) -> int:
    for info in store.info():
        text = render_knowledge(info.knowledge)
        print(f"{info.name}\tclips={info.n_clips}\t{text}")
    return 0


def cmd_identify(store: ProfileStore, args) -> int:
    rag = _rag(store, args)
    for f in args.files:
        print(json.dumps({"file": f, **rag.context(Path(f).read_bytes())}))
    return 0


def cmd_forget(store: ProfileStore, args) -> int:
    key = args.what if args.kind in ("ownership", "preference") else ""
    value = args.what if args.kind == "note" else ""
    print(f"removed {store.remove_knowledge(args.name, args.kind, key, value)} entries")
    return 0


def cmd_export(store: ProfileStore, args) -> int:
    text = dumps(store.export_json())
    if args.file == "-":
        print(text)
    else:
        Path(args.file).write_text(text)
    return 0


def cmd_import(store: ProfileStore, args) -> int:
    rag = _rag(store, args)
    data = json.loads(sys.stdin.read() if args.file == "-" else Path(args.file).read_text())
    names = store.import_json(
        data, rag.model.speaker_model, rag.model_version, replace=args.replace
    )
    print(f"imported {len(names)} speakers: {', '.join(names)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="voice_profiles", description=__doc__.split("\n")[0])
    p.add_argument("--db", default=DEFAULT_DB, help="profile store (SQLite)")
    p.add_argument("--model", default="", help="scoring model (default: the shipped one)")
    p.add_argument(
        "--threshold", type=float, default=None, help="accept score (default: the calibrated one)"
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("enroll", help="enroll audio files or synthesized utterances")
    e.add_argument("name")
    e.add_argument("files", nargs="*")
    e.add_argument("--voice", help="voice bank key, e.g. en-us+m3:p50:s160")
    e.add_argument("--n", type=int, default=20, help="synthesized utterances with --voice")
    e.set_defaults(fn=cmd_enroll)
    o = sub.add_parser("own", help="the speaker owns an object")
    o.add_argument("name")
    o.add_argument("object")
    o.add_argument("--alias", default="", help="what they call it (default: last word)")
    o.set_defaults(fn=lambda s, a: s.add_knowledge(a.name, Ownership(a.object, a.alias)))
    pr = sub.add_parser("prefer", help="a preference, e.g. place left")
    pr.add_argument("name")
    pr.add_argument("key")
    pr.add_argument("value")
    pr.set_defaults(fn=lambda s, a: s.add_knowledge(a.name, Preference(a.key, a.value)))
    n = sub.add_parser("note", help="free-text knowledge")
    n.add_argument("name")
    n.add_argument("text")
    n.set_defaults(fn=lambda s, a: s.add_knowledge(a.name, a.text))
    f = sub.add_parser("forget", help="remove knowledge")
    f.add_argument("name")
    f.add_argument("kind", choices=("ownership", "preference", "note", "all"))
    f.add_argument("what", nargs="?", default="", help="alias, preference key or note text")
    f.set_defaults(fn=cmd_forget)
    sub.add_parser("list", help="speakers, clip counts, knowledge").set_defaults(fn=cmd_list)
    sh = sub.add_parser("show", help="the knowledge text the policy sees")
    sh.add_argument("name")
    sh.set_defaults(fn=lambda s, a: print(render_knowledge(s.knowledge(a.name))))
    i = sub.add_parser("identify", help="identify audio files")
    i.add_argument("files", nargs="+")
    i.set_defaults(fn=cmd_identify)
    d = sub.add_parser("delete", help="delete a speaker and all their data")
    d.add_argument("name")
    d.set_defaults(fn=lambda s, a: s.delete_speaker(a.name))
    x = sub.add_parser("export", help="write every profile as JSON ('-' for stdout)")
    x.add_argument("file")
    x.set_defaults(fn=cmd_export)
    im = sub.add_parser("import", help="read profiles from JSON ('-' for stdin)")
    im.add_argument("file")
    im.add_argument("--replace", action="store_true", help="replace speakers of the same name")
    im.set_defaults(fn=cmd_import)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with ProfileStore(args.db) as store:
            rc = args.fn(store, args)
    except (ValueError, OSError) as exc:  # StoreError, KnowledgeError, ClipError, VoiceError
        print(f"voice_profiles: error: {exc}", file=sys.stderr)
        return 1
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":
    sys.exit(main())
