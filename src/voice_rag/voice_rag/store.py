"""The profile store: speakers, their enrollment features and speaker model (the scoring
model's vector per speaker, in the `centroid` column), and their knowledge, in one SQLite
file (WAL journal, so one process can enroll while another identifies).

Every change is one transaction: a process killed mid-enrollment keeps every clip it had
committed and never leaves a half-written speaker. The schema carries a version
(PRAGMA user_version) and opening an older file migrates it in place.

    store = ProfileStore("profiles.db")
    store.add_features("alice", feats, clip_ids=["3fa2..."], centroid=c, model_version="v")
    store.add_knowledge("alice", Ownership("blue cup"))
    store.centroids()   # {"alice": (centroid, model_version)}
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from voice_rag.knowledge import Knowledge, KnowledgeError, Ownership, Preference

SCHEMA_VERSION = 2
DEFAULT_DB = "~/.vlas/voice_profiles.db"
EXPORT_FORMAT = "vlas-voice-profiles-1"


class StoreError(ValueError):
    """A request the store refuses (unknown speaker, bad name, bad import)."""


def _v1(db: sqlite3.Connection) -> None:
    # one statement at a time: executescript would commit the migration's transaction
    script = """
        CREATE TABLE speakers (
            id INTEGER PRIMARY KEY,
            name TEXT NOT NULL UNIQUE,
            created REAL NOT NULL,
            centroid BLOB,
            model_version TEXT
        );
        CREATE TABLE enrollments (
            id INTEGER PRIMARY KEY,
            speaker_id INTEGER NOT NULL REFERENCES speakers(id) ON DELETE CASCADE,
            features BLOB NOT NULL,
            dim INTEGER NOT NULL,
            created REAL NOT NULL
        );
        CREATE TABLE knowledge (
            id INTEGER PRIMARY KEY,
            speaker_id INTEGER NOT NULL REFERENCES speakers(id) ON DELETE CASCADE,
            kind TEXT NOT NULL CHECK (kind IN ('ownership', 'preference', 'note')),
            key TEXT NOT NULL,
            value TEXT NOT NULL,
            created REAL NOT NULL
        );
        """
    for statement in script.split(";"):
        if statement.strip():
            db.execute(statement)


def _v2(db: sqlite3.Connection) -> None:
    """Enrollment clips carry their clip_id, so enrolling the same clip twice is a no-op."""
    db.execute("ALTER TABLE enrollments ADD COLUMN clip_id TEXT")
    db.execute(
        "CREATE UNIQUE INDEX enrollments_clip ON enrollments(speaker_id, clip_id) "
        "WHERE clip_id IS NOT NULL"
    )


MIGRATIONS: dict[int, Callable[[sqlite3.Connection], None]] = {1: _v1, 2: _v2}


@dataclass(frozen=True)
class SpeakerInfo:
    name: str
    n_clips: int
    created: float
    model_version: str | None
    knowledge: Knowledge


def _name(name: str) -> str:
    name = str(name).strip()
    if not name or len(name) > 64 or name.lower() == "unknown":
        raise StoreError(f"speaker name must be 1..64 characters and not 'unknown', got {name!r}")
    return name


class ProfileStore:
    """One connection to the profile database; make one per thread or process."""

    def __init__(self, path: str | Path, timeout_s: float = 10.0):
        self.path = Path(path).expanduser()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, timeout=timeout_s, isolation_level=None)
        self._tx_depth = 0
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=FULL")
        self.db.execute("PRAGMA foreign_keys=ON")
        self.migrate()

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> ProfileStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- schema ---------------------------------------------------------------------------

    @property
    def schema_version(self) -> int:
        return self.db.execute("PRAGMA user_version").fetchone()[0]

    def migrate(self) -> None:
        """Apply each missing migration in its own transaction, in order."""
        with self.transaction():
            version = self.schema_version
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path} has schema version {version}, newer than this code's "
                    f"{SCHEMA_VERSION}"
                )
            for v in range(version + 1, SCHEMA_VERSION + 1):
                MIGRATIONS[v](self.db)
                self.db.execute(f"PRAGMA user_version={v}")

    @contextmanager
    def transaction(self):
        """BEGIN IMMEDIATE ... COMMIT (ROLLBACK on error): writers queue instead of failing.

        Nested uses join the outermost one, so several writes (a replace: delete, then add)
        commit together or not at all, whatever kills the process in between."""
        outer = self._tx_depth == 0
        if outer:
            self.db.execute("BEGIN IMMEDIATE")
        self._tx_depth += 1
        ok = False
        try:
            yield
            ok = True
        finally:
            self._tx_depth -= 1
            if outer:
                self.db.execute("COMMIT" if ok else "ROLLBACK")

    def data_version(self) -> int:
        """Changes when another connection commits: a cheap 'reload?' check."""
        return self.db.execute("PRAGMA data_version").fetchone()[0]

    # -- speakers and enrollment ------------------------------------------------------------

    def _speaker_id(self, name: str, create: bool = False) -> int:
        row = self.db.execute("SELECT id FROM speakers WHERE name=?", (name,)).fetchone()
        if row:
            return row[0]
        if not create:
            raise StoreError(f"no speaker named {name!r}")
        cur = self.db.execute(
            "INSERT INTO speakers(name, created) VALUES (?, ?)", (_name(name), time.time())
        )
        return cur.lastrowid

    def add_speaker(self, name: str) -> None:
        with self.transaction():
            self._speaker_id(_name(name), create=True)

    def speakers(self) -> list[str]:
        return [r[0] for r in self.db.execute("SELECT name FROM speakers ORDER BY name")]

    def delete_speaker(self, name: str) -> None:
        with self.transaction():
            sid = self._speaker_id(name)
            self.db.execute("DELETE FROM speakers WHERE id=?", (sid,))

    def add_features(
        self,
        name: str,
        features: np.ndarray,
        centroid_fn: Callable[[np.ndarray], np.ndarray],
        model_version: str,
        clip_ids: list[str | None] | None = None,
    ) -> int:
        """Store enrollment features (N, D) and the recomputed centroid in one transaction.

        `centroid_fn` maps all of the speaker's features to its speaker model
        (ScoringModel.speaker_model: the centroid and the offset). Returns the number
        of clips the speaker has afterwards; a clip_id already enrolled is skipped.
        """
        feats = np.atleast_2d(np.asarray(features, dtype=np.float32))
        ids = list(clip_ids) if clip_ids is not None else [None] * len(feats)
        if len(ids) != len(feats):
            raise StoreError(f"{len(feats)} feature rows but {len(ids)} clip ids")
        if not np.isfinite(feats).all():
            raise StoreError("enrollment features hold non-finite values")
        with self.transaction():
            sid = self._speaker_id(_name(name), create=True)
            now = time.time()
            self.db.executemany(
                "INSERT OR IGNORE INTO enrollments(speaker_id, features, dim, clip_id, created) "
                "VALUES (?, ?, ?, ?, ?)",
                [
                    (sid, f.tobytes(), f.shape[0], cid, now)
                    for f, cid in zip(feats, ids, strict=True)
                ],
            )
            everything = self._features(sid)
            centroid = np.asarray(centroid_fn(everything), dtype=np.float32)
            self.db.execute(
                "UPDATE speakers SET centroid=?, model_version=? WHERE id=?",
                (centroid.tobytes(), model_version, sid),
            )
            return len(everything)

    def _features(self, sid: int) -> np.ndarray:
        rows = self.db.execute(
            "SELECT features FROM enrollments WHERE speaker_id=? ORDER BY id", (sid,)
        ).fetchall()
        return (
            np.stack([np.frombuffer(r[0], dtype=np.float32) for r in rows])
            if rows
            else np.zeros((0, 0), np.float32)
        )

    def features(self, name: str) -> np.ndarray:
        return self._features(self._speaker_id(name))

    def centroids(self) -> dict[str, tuple[np.ndarray, str | None]]:
        """{name: (centroid, model_version)} of every speaker with at least one clip."""
        rows = self.db.execute(
            "SELECT name, centroid, model_version FROM speakers WHERE centroid IS NOT NULL"
        ).fetchall()
        return {n: (np.frombuffer(c, dtype=np.float32).copy(), v) for n, c, v in rows}

    def recompute_centroids(
        self, centroid_fn: Callable[[np.ndarray], np.ndarray], model_version: str
    ) -> list[str]:
        """Rebuild the centroids made by another scoring model; returns the names rebuilt."""
        done = []
        with self.transaction():
            rows = self.db.execute(
                "SELECT id, name FROM speakers WHERE model_version IS NOT ? "
                "AND EXISTS (SELECT 1 FROM enrollments e WHERE e.speaker_id = speakers.id)",
                (model_version,),
            ).fetchall()
            for sid, name in rows:
                c = np.asarray(centroid_fn(self._features(sid)), dtype=np.float32)
                self.db.execute(
                    "UPDATE speakers SET centroid=?, model_version=? WHERE id=?",
                    (c.tobytes(), model_version, sid),
                )
                done.append(name)
        return done

    # -- knowledge -----------------------------------------------------------------------------

    def add_knowledge(self, name: str, item: Ownership | Preference | str) -> None:
        """Add one entry; an ownership of the same alias or a preference of the same key is
        replaced, so the latest statement wins."""
        if isinstance(item, Ownership):
            kind, key, value = "ownership", item.alias, item.object
        elif isinstance(item, Preference):
            kind, key, value = "preference", item.key, item.value
        elif isinstance(item, str) and item.strip():
            kind, key, value = "note", "", " ".join(item.split())
        else:
            raise KnowledgeError(f"not a knowledge entry: {item!r}")
        with self.transaction():
            sid = self._speaker_id(_name(name), create=True)
            if kind != "note":
                self.db.execute(
                    "DELETE FROM knowledge WHERE speaker_id=? AND kind=? AND key=?",
                    (sid, kind, key),
                )
            self.db.execute(
                "INSERT INTO knowledge(speaker_id, kind, key, value, created) VALUES (?,?,?,?,?)",
                (sid, kind, key, value, time.time()),
            )

    def tell(self, name: str, knowledge: Knowledge, replace: bool = False) -> None:
        """Add every entry of `knowledge` (`replace`: instead of what `name` held), whole or
        not at all."""
        with self.transaction():
            if replace and name in self.speakers():
                self.remove_knowledge(name, "all")
            for item in [*knowledge.ownership, *knowledge.preferences, *knowledge.notes]:
                self.add_knowledge(name, item)

    def remove_knowledge(self, name: str, kind: str, key: str = "", value: str = "") -> int:
        """Remove entries of `kind` ('ownership' by alias, 'preference' by key, 'note' by
        text, or 'all'); returns how many were removed."""
        sid = self._speaker_id(name)
        with self.transaction():
            if kind == "all":
                cur = self.db.execute("DELETE FROM knowledge WHERE speaker_id=?", (sid,))
            elif kind == "note":
                cur = self.db.execute(
                    "DELETE FROM knowledge WHERE speaker_id=? AND kind='note' AND value=?",
                    (sid, " ".join(value.split())),
                )
            elif kind in ("ownership", "preference"):
                cur = self.db.execute(
                    "DELETE FROM knowledge WHERE speaker_id=? AND kind=? AND key=?",
                    (sid, kind, key.strip().lower()),
                )
            else:
                raise StoreError(f"kind must be ownership, preference, note or all, got {kind!r}")
            return cur.rowcount

    def knowledge(self, name: str) -> Knowledge:
        rows = self.db.execute(
            "SELECT kind, key, value FROM knowledge WHERE speaker_id=? ORDER BY id",
            (self._speaker_id(name),),
        ).fetchall()
        k = Knowledge()
        for kind, key, value in rows:
            if kind == "ownership":
                k.ownership.append(Ownership(value, key))
            elif kind == "preference":
                k.preferences.append(Preference(key, value))
            else:
                k.notes.append(value)
        return k

    def info(self) -> list[SpeakerInfo]:
        rows = self.db.execute(
            "SELECT s.name, COUNT(e.id), s.created, s.model_version FROM speakers s "
            "LEFT JOIN enrollments e ON e.speaker_id = s.id GROUP BY s.id ORDER BY s.name"
        ).fetchall()
        return [SpeakerInfo(n, c, t, v, self.knowledge(n)) for n, c, t, v in rows]

    # -- export / import ----------------------------------------------------------------------

    def export_json(self) -> dict:
        speakers = []
        for info in self.info():
            feats = self.features(info.name)
            speakers.append(
                {
                    "name": info.name,
                    "features": feats.round(7).tolist(),
                    "knowledge": info.knowledge.to_dict(),
                }
            )
        return {"format": EXPORT_FORMAT, "schema_version": SCHEMA_VERSION, "speakers": speakers}

    def import_json(
        self,
        data: dict,
        centroid_fn: Callable[[np.ndarray], np.ndarray],
        model_version: str,
        replace: bool = False,
    ) -> list[str]:
        """Load an export in one transaction; an existing speaker is merged into, or replaced
        with `replace`."""
        if not isinstance(data, dict) or data.get("format") != EXPORT_FORMAT:
            raise StoreError(f"not a {EXPORT_FORMAT} export")
        with self.transaction():
            return self._import_speakers(data, centroid_fn, model_version, replace)

    def _import_speakers(self, data, centroid_fn, model_version, replace) -> list[str]:
        names = []
        for sp in data.get("speakers", []):
            name = _name(sp.get("name", ""))
            knowledge = Knowledge.from_dict(sp.get("knowledge", {}))
            feats = np.asarray(sp.get("features", []), dtype=np.float32)
            if replace and name in self.speakers():
                self.delete_speaker(name)
            if feats.size:
                self.add_features(name, feats, centroid_fn, model_version)
            else:
                self.add_speaker(name) if name not in self.speakers() else None
            self.tell(name, knowledge)
            names.append(name)
        return names


def dumps(data: dict) -> str:
    return json.dumps(data, indent=1)
