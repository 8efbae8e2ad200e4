"""The SQLite profile store: migrations, knowledge, export/import, two processes at once,
and a kill -9 mid-enrollment that keeps every committed clip."""

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from voice_rag.knowledge import Ownership, Preference, render_knowledge
from voice_rag.store import SCHEMA_VERSION, ProfileStore, StoreError, _v1


def mean_centroid(f):
    c = f.mean(axis=0)
    return c / np.linalg.norm(c)


def feats(n, d=8, seed=0):
    return np.random.default_rng(seed).standard_normal((n, d)).astype(np.float32)


def test_fresh_store_is_wal_at_the_current_schema(tmp_path):
    with ProfileStore(tmp_path / "p.db") as s:
        assert s.schema_version == SCHEMA_VERSION
        assert s.db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_v1_file_is_migrated_keeping_its_data(tmp_path):
    path = tmp_path / "old.db"
    db = sqlite3.connect(path)
    _v1(db)
    db.execute("PRAGMA user_version=1")
    db.execute("INSERT INTO speakers(name, created) VALUES ('alice', 0)")
    db.execute(
        "INSERT INTO knowledge(speaker_id, kind, key, value, created) "
        "VALUES (1, 'ownership', 'cup', 'blue cup', 0)"
    )
    db.commit()
    db.close()
    with ProfileStore(path) as s:
        assert s.schema_version == SCHEMA_VERSION
        assert render_knowledge(s.knowledge("alice")) == "my cup is the blue cup."
        # v2 feature: a clip enrolled twice counts once
        f = feats(1)
        s.add_features("alice", f, mean_centroid, "m", clip_ids=["abc"])
        assert s.add_features("alice", f, mean_centroid, "m", clip_ids=["abc"]) == 1


def test_newer_schema_is_refused(tmp_path):
    path = tmp_path / "new.db"
    with ProfileStore(path) as s:
        s.db.execute(f"PRAGMA user_version={SCHEMA_VERSION + 1}")
    with pytest.raises(StoreError, match="newer"):
        ProfileStore(path)


def test_enrollment_centroid_knowledge_and_delete(tmp_path):
    with ProfileStore(tmp_path / "p.db") as s:
        assert s.add_features("alice", feats(3), mean_centroid, "m1") == 3
        assert s.add_features("alice", feats(2, seed=1), mean_centroid, "m1") == 5
        c, version = s.centroids()["alice"]
        np.testing.assert_allclose(c, mean_centroid(s.features("alice")), atol=1e-6)
        assert version == "m1"
        s.add_knowledge("alice", Ownership("blue cup"))
        s.add_knowledge("alice", Ownership("green cup"))  # same alias: the latest wins
        s.add_knowledge("alice", Preference("place", "left"))
        s.add_knowledge("alice", "i am left handed")
        assert render_knowledge(s.knowledge("alice")) == (
            "my cup is the green cup. i like things put on the left. i am left handed."
        )
        assert s.remove_knowledge("alice", "preference", "place") == 1
        assert s.remove_knowledge("alice", "note", value="i am left handed") == 1
        assert render_knowledge(s.knowledge("alice")) == "my cup is the green cup."
        assert s.recompute_centroids(lambda f: f[0], "m2") == ["alice"]
        assert s.centroids()["alice"][1] == "m2"
        s.delete_speaker("alice")
        assert s.speakers() == [] and s.centroids() == {}
        n_rows = s.db.execute("SELECT COUNT(*) FROM enrollments").fetchone()[0]
        assert n_rows == 0  # cascade
        with pytest.raises(StoreError, match="no speaker"):
            s.knowledge("alice")
        for bad in ("", "unknown", "x" * 65):
            with pytest.raises(StoreError, match="name"):
                s.add_speaker(bad)
        with pytest.raises(StoreError, match="non-finite"):
            s.add_features("bob", np.full((1, 8), np.nan, np.float32), mean_centroid, "m")
        assert "bob" not in s.speakers()  # the failed transaction left nothing behind


def test_export_import_round_trip(tmp_path):
    with ProfileStore(tmp_path / "a.db") as a:
        a.add_features("alice", feats(4), mean_centroid, "m")
        a.add_knowledge("alice", Ownership("red block", "block"))
        a.add_speaker("carol")
        a.add_knowledge("carol", Preference("place", "right"))
        data = json.loads(json.dumps(a.export_json()))
    with ProfileStore(tmp_path / "b.db") as b:
        assert b.import_json(data, mean_centroid, "m") == ["alice", "carol"]
        np.testing.assert_allclose(b.features("alice"), feats(4), atol=1e-6)
        assert render_knowledge(b.knowledge("alice")) == "my block is the red block."
        assert render_knowledge(b.knowledge("carol")) == "i like things put on the right."
        b.import_json(data, mean_centroid, "m", replace=True)
        assert len(b.features("alice")) == 4
        with pytest.raises(StoreError, match="export"):
            b.import_json({"speakers": []}, mean_centroid, "m")


def test_a_replacing_import_that_fails_midway_changes_nothing(tmp_path):
    with ProfileStore(tmp_path / "a.db") as a:
        a.add_features("alice", feats(4), mean_centroid, "m")
        a.add_knowledge("alice", Ownership("red block", "block"))
        data = json.loads(json.dumps(a.export_json()))
        data["speakers"][0]["knowledge"] = {"ownership": [{"object": "blue cup", "alias": "cup"}]}

        def failing(x):
            raise RuntimeError("killed mid-import")

        with pytest.raises(RuntimeError):
            a.import_json(data, failing, "m", replace=True)  # delete ran, then the add failed
        assert len(a.features("alice")) == 4  # the delete was rolled back with it
        assert render_knowledge(a.knowledge("alice")) == "my block is the red block."
        a.import_json(data, mean_centroid, "m", replace=True)
        assert render_knowledge(a.knowledge("alice")) == "my cup is the blue cup."


WRITER = textwrap.dedent(
    """
    import sys, time, numpy as np
    from voice_rag.store import ProfileStore
    s = ProfileStore(sys.argv[1])
    rng = np.random.default_rng(int(sys.argv[3]))
    for i in range(int(sys.argv[2])):
        f = rng.standard_normal((1, 8)).astype(np.float32)
        n = s.add_features(f"spk{i % 5}", f, lambda x: x.mean(axis=0), "m", clip_ids=[f"c{sys.argv[3]}-{i}"])
        print(f"committed {i}", flush=True)
        time.sleep(float(sys.argv[4]))
    """
)


def test_two_processes_enroll_while_a_third_reads(tmp_path):
    path = str(tmp_path / "p.db")
    ProfileStore(path).close()
    writers = [
        subprocess.Popen(
            [sys.executable, "-c", WRITER, path, "60", str(k), "0"], stdout=subprocess.PIPE
        )
        for k in range(2)
    ]
    reads = 0
    with ProfileStore(path) as r:
        while any(w.poll() is None for w in writers):
            r.centroids()
            reads += 1
    for w in writers:
        out, _ = w.communicate()
        assert w.returncode == 0 and out.decode().count("committed") == 60
    with ProfileStore(path) as s:
        assert sum(len(s.features(n)) for n in s.speakers()) == 120
        assert sorted(s.speakers()) == [f"spk{i}" for i in range(5)]
    assert reads > 0


def test_kill_mid_enrollment_keeps_every_committed_clip(tmp_path):
    path = str(tmp_path / "p.db")
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, path, "1000", "7", "0.01"], stdout=subprocess.PIPE
    )
    committed = -1
    for line in proc.stdout:
        committed = int(line.split()[1])
        if committed >= 20:
            break
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with ProfileStore(path) as s:
        assert s.db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        total = sum(len(s.features(n)) for n in s.speakers())
        assert total >= committed + 1
        for name, (c, _) in s.centroids().items():  # each centroid matches its clips
            np.testing.assert_allclose(c, s.features(name).mean(axis=0), atol=1e-5)
