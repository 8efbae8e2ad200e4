"""voice_profiles end to end in one store: enroll from a voice and from files, knowledge,
list/show, identify, export/import, delete, and clear errors with exit code 1."""

import json

import pytest
from vlas_speech.voices import ENROLLMENT_SENTENCES, Voice, synthesize
from voice_rag.cli import main

ALICE = "en-us+f2:p65:s160"
BOB = Voice.from_key("en-029+boris:p35:s140")


def run(db, *argv):
    # threshold: see tests/voice_rag/test_service.py
    return main(["--db", str(db), "--threshold", "-0.3", *argv])


def test_profiles_lifecycle(tmp_path, capsys):
    db = tmp_path / "p.db"
    assert run(db, "enroll", "alice", "--voice", ALICE, "--n", "6") == 0
    assert capsys.readouterr().out.count("enrolled alice") == 6
    files = []
    for i, text in enumerate(ENROLLMENT_SENTENCES[:6]):
        files.append(tmp_path / f"bob{i}.wav")
        files[-1].write_bytes(synthesize(text, BOB))
    assert run(db, "enroll", "bob", *map(str, files)) == 0
    assert "(clips 6)" in capsys.readouterr().out
    assert run(db, "own", "alice", "blue cup") == 0
    assert run(db, "own", "alice", "red block", "--alias", "cube") == 0
    assert run(db, "prefer", "alice", "place", "right") == 0
    assert run(db, "note", "bob", "I am left handed") == 0
    capsys.readouterr()
    assert run(db, "show", "alice") == 0
    alice_text = "my cube is the red block. my cup is the blue cup. i like things put on the right."
    assert capsys.readouterr().out.strip() == alice_text
    assert run(db, "forget", "alice", "ownership", "cube") == 0
    assert "removed 1" in capsys.readouterr().out
    assert run(db, "list") == 0
    listing = capsys.readouterr().out
    assert "alice\tclips=6\tmy cup is the blue cup. i like things put on the right.\n" in listing
    assert "bob\tclips=6\ti am left handed." in listing

    probe = tmp_path / "probe.wav"
    probe.write_bytes(synthesize("please pick up my cup", Voice.from_key(ALICE)))
    assert run(db, "identify", str(probe)) == 0
    ctx = json.loads(capsys.readouterr().out)
    alice_text = "my cup is the blue cup. i like things put on the right."
    assert (ctx["speaker"], ctx["knowledge"]) == ("alice", alice_text)

    export = tmp_path / "profiles.json"
    assert run(db, "export", str(export)) == 0
    other = tmp_path / "other.db"
    assert run(other, "import", str(export)) == 0
    assert "imported 2 speakers: alice, bob" in capsys.readouterr().out
    assert run(other, "identify", str(probe)) == 0
    assert json.loads(capsys.readouterr().out)["speaker"] == "alice"
    assert run(other, "delete", "alice") == 0
    assert run(other, "identify", str(probe)) == 0
    assert json.loads(capsys.readouterr().out)["speaker"] == "unknown"


@pytest.mark.parametrize(
    "argv,match",
    [
        (["enroll", "carol"], "audio files or --voice"),
        (["enroll", "carol", "--voice", "en-us+nobody:p50:s160"], "variant"),
        (["enroll", "carol", "missing.wav"], "No such file"),
        (["show", "nobody"], "no speaker"),
        (["own", "unknown", "blue cup"], "not 'unknown'"),
        (["import", "bad.json"], "No such file"),
    ],
)
def test_errors_exit_1_with_a_message(tmp_path, capsys, argv, match):
    assert run(tmp_path / "p.db", *argv) == 1
    assert match in capsys.readouterr().err


def test_a_non_audio_file_is_refused_by_name(tmp_path, capsys):
    junk = tmp_path / "notes.wav"
    junk.write_text("not audio at all")
    assert run(tmp_path / "p.db", "enroll", "carol", str(junk)) == 1
    assert "not a decodable audio file" in capsys.readouterr().err
