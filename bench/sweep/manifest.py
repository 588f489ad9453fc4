"""A sweep's cases and its manifest: what makes a sweep resumable.

``expand(spec)`` turns a sweep file (``bench.sweep.spec``) into its cases, the cartesian
product of sea states x seeds x controllers x plant and arm values x design points, in a
stable order: seed index first (so ``first(cases, n)`` of a sweep with more seeds than it can
run takes whole blocks: every sea state and controller of seed 0, then of seed 1, ...), then
the file's order of each factor. Each case is frozen with

``id``
    ``<slug>-<hash>``: a readable slug (sea state, seed index, controller, parameter values,
    design point) and the first 12 hex digits of the SHA-256 of its factor values; derived
    from what the case is, not from its place in the list, so adding seeds, sea states or
    controllers leaves every existing case's id alone;
``factors``
    ``{"sea_state", "seed_index", "controller", "plant.<path>", "arm.<path>",
    "design_point", ...}``: only those the sweep varies;
``streams``
    its ``waves``, ``sensor_noise`` and ``calibration`` seeds (``bench.sweep.seeds``);
``motion``
    the motion spec it plays (the wave seed in it), validated by ``motionspec.parse_spec``;
``digest``
    the SHA-256 of all three: a rerun into an output folder whose cases have the same id but
    play something else (the file's duration changed, say) is refused, not mixed.

The output folder of a sweep::

    OUT/manifest.json        every case and its status, written first (atomically)
    OUT/rows/<case_id>.json  one result row per finished case (``mark_done``, atomically)

A rerun (``pending``) skips the cases with a finished row; an error row (``"outcome":
"error"``) is not finished, so the case runs again. Every file is written to a temporary file
in the same folder and moved over the old one with ``os.replace``, so a crash mid-write leaves
the previous file whole (and at worst a stray ``.NAME.*.tmp``, which readers ignore). One
sweep client writes to an output folder at a time.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from seabench.drivers.errors import SeabenchError

from seabench.bench.sweep.seeds import STREAMS, case_streams
from seabench.bench.sweep.spec import SweepSpec

MANIFEST_FILE = "manifest.json"
ROWS_DIR = "rows"
FORMAT = "seabench-sweep-manifest/1"
STATUSES = ("pending", "done", "error")
CASE_ID = re.compile(r"^[a-z0-9][a-z0-9._-]{0,79}$")
SLUG_MAX = 60
HASH_HEX = 12


class ManifestError(SeabenchError):
    """A sweep's output folder cannot be read or does not belong to these cases; the message
    names the file."""


class Case(BaseModel):
    """One case of a sweep (see the module's docstring)."""
    model_config = ConfigDict(frozen=True, extra="forbid")
    id: str = Field(pattern=CASE_ID.pattern)
    slug: str
    factors: dict[str, Any]
    streams: dict[str, int]
    motion: dict[str, Any]
    digest: str
    #: the sea state's name (its slug: a preset, an irregular sea's, an RAO sea's ``name``),
    #: for reports; not part of the id or the digest ("" in manifests written before it)
    sea: str = ""

    @property
    def sea_state(self) -> str:
        return self.factors["sea_state"]

    @property
    def seed_index(self) -> int:
        return self.factors["seed_index"]


def _canonical(obj: Any) -> str:
    """JSON text that is the same for equal values (sorted keys, no spaces, floats by repr)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _token(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def case_id(slug: str, factors: dict[str, Any]) -> str:
    """``<slug>-<12 hex>``: the slug made file-safe (lower case, letters, digits, ``._-``, at
    most 60 characters) and the head of the SHA-256 of the factors' canonical JSON."""
    digest = hashlib.sha256(_canonical(factors).encode()).hexdigest()[:HASH_HEX]
    safe = re.sub(r"[^a-z0-9._-]+", "-", slug.lower()).strip("-._")[:SLUG_MAX].rstrip("-._")
    return f"{safe or 'case'}-{digest}"


def _slug(sea_slug: str, factors: dict[str, Any]) -> str:
    """Sea state, ``s<seed index>``, controller, ``<parameter><value>`` per plant or arm
    factor, ``d<j>`` for design point j (its values follow it in the factors, and only in the
    hash: they are long)."""
    parts = [sea_slug, f"s{factors['seed_index']}"]
    for name, value in factors.items():
        if name in ("sea_state", "seed_index"):
            continue
        if name == "design_point":
            parts.append(f"d{value}")
            break
        parts.append(str(value) if name == "controller"
                     else f"{name.rsplit('.', 1)[-1]}{_token(value)}")
    return "-".join(parts)


def make_case(sea_slug: str, factors: dict[str, Any], streams: dict[str, int],
              motion: dict[str, Any]) -> Case:
    """A frozen case; its id from the slug and factor values, its digest from everything."""
    slug = _slug(sea_slug, factors)
    digest = hashlib.sha256(_canonical({"factors": factors, "streams": streams,
                                        "motion": motion}).encode()).hexdigest()[:16]
    return Case(id=case_id(slug, factors), slug=slug, factors=factors, streams=streams,
                motion=motion, digest=digest, sea=sea_slug)


def expand(spec: SweepSpec) -> list[Case]:
    """Every case of ``spec`` (from ``load_sweep`` / ``parse_sweep``), seed index first; its
    count is ``spec.case_count()``. Raises ValueError for a spec whose sea states were not
    resolved or whose cases would share an id."""
    seas = spec.sea_states
    if not seas:
        raise ValueError("the spec's sea states are not resolved: read it with load_sweep or "
                         "parse_sweep")
    controllers = spec.factors.controller or [None]
    levels = spec.factors.named_levels()
    combos = list(itertools.product(*levels.values()))
    points = spec.design_points()
    cases: list[Case] = []
    seen: dict[str, Case] = {}
    for k in range(spec.factors.seeds):
        for sea in seas:
            streams = case_streams(spec.root_seed, sea.streams_key, k)
            motion = sea.motion_for(streams["waves"])
            for ctrl in controllers:
                for combo in combos:
                    for j, point in enumerate(points):
                        factors: dict[str, Any] = {"sea_state": sea.key, "seed_index": k}
                        if ctrl is not None:
                            factors["controller"] = ctrl
                        factors.update(zip(levels, combo))
                        if spec.design is not None:
                            factors["design_point"] = j
                            factors.update(point)
                        case = make_case(sea.slug, factors, streams, motion)
                        if case.id in seen:
                            raise ValueError(f"cases {seen[case.id].factors} and {factors} "
                                             f"share the id {case.id}")
                        seen[case.id] = case
                        cases.append(case)
    return cases


def first(cases: Iterable[Case], n: int | None) -> list[Case]:
    """``--limit N``: the first ``n`` cases (all for None) in the stable order, seed index
    first and otherwise the order given (``expand``'s), so that a limited run takes the same
    cases every time and whole seed blocks."""
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 0):
        raise ValueError(f"--limit must be a whole number >= 0 (got {n!r})")
    ordered = sorted(cases, key=lambda c: c.seed_index)   # stable: ties keep their order
    return ordered if n is None else ordered[:n]


# -- files ----------------------------------------------------------------------------------
def _json_default(obj: Any) -> Any:
    item = getattr(obj, "item", None)    # numpy scalars
    if callable(item):
        return item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def write_text_atomic(path: Path, text: str) -> None:
    """``text`` to ``path`` through a temporary file in the same folder, flushed to disk and
    moved over ``path`` with ``os.replace`` (atomic on POSIX and Windows): a reader sees the
    old file or the new one, never a part. The temporary file is removed if writing fails."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    if hasattr(os, "O_DIRECTORY"):     # the rename itself durable (POSIX)
        try:
            dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        except OSError:
            return
        try:
            os.fsync(dfd)
        except OSError:
            pass
        finally:
            os.close(dfd)


def _row_path(out_dir: str | Path, case_id: str) -> Path:
    if not isinstance(case_id, str) or not CASE_ID.fullmatch(case_id):
        raise ValueError(f"not a case id: {case_id!r}")
    return Path(out_dir) / ROWS_DIR / f"{case_id}.json"


def read_row(out_dir: str | Path, case_id: str) -> dict | None:
    """The result row of a case, or None when there is none (or it cannot be read)."""
    try:
        row = json.loads(_row_path(out_dir, case_id).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return row if isinstance(row, dict) else None


def _finished(row: dict | None, case: Case, retry_errors: bool = True) -> bool:
    if row is None or row.get("case_digest", case.digest) != case.digest:
        return False
    return not (retry_errors and row.get("outcome") == "error")


def _status(row: dict | None, case: Case) -> str:
    if row is None or row.get("case_digest", case.digest) != case.digest:
        return "pending"
    return "error" if row.get("outcome") == "error" else "done"


def mark_done(out_dir: str | Path, case: Case | str, row: dict) -> Path:
    """Write a case's result row, ``OUT/rows/<case_id>.json``, atomically. Given the Case
    (not only its id) the row records its digest, so that a row of a different case under
    the same id never counts as finished. A row with ``"outcome": "error"`` is an error row:
    kept, but the case stays pending. Returns the row's path."""
    cid = case.id if isinstance(case, Case) else case
    path = _row_path(out_dir, cid)
    if not isinstance(row, dict):
        raise TypeError(f"a result row is a dict (got {type(row).__name__})")
    data = {**row, "case_id": cid}
    if isinstance(case, Case):
        data["case_digest"] = case.digest
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(data, allow_nan=False, default=_json_default) + "\n")
    return path


def pending(out_dir: str | Path, cases: Iterable[Case], *, retry_errors: bool = True
            ) -> list[Case]:
    """The cases without a finished result row, in the order given: what a rerun runs.
    With ``retry_errors`` (the default) a case whose row is an error row is pending too."""
    return [c for c in cases if not _finished(read_row(out_dir, c.id), c, retry_errors)]


@dataclass(frozen=True)
class Manifest:
    """A sweep's manifest as read back: its header (sweep, source, sha256, root_seed,
    measurements, count), its cases in order, and each case's status when it was written."""
    header: dict
    cases: list[Case]
    status: dict[str, str]


def _header(spec: SweepSpec | None, count: int) -> dict:
    head: dict[str, Any] = {"format": FORMAT}
    if spec is not None:
        head.update(sweep=spec.name, source=spec.source, sha256=spec.sha256,
                    root_seed=spec.root_seed, measurements=list(spec.measurements.keep))
    head.update(count=count, streams=list(STREAMS))
    return head


def write_manifest(cases: list[Case], out_dir: str | Path, spec: SweepSpec | None = None
                   ) -> Path:
    """Write ``OUT/manifest.json``: the header (from ``spec`` when given) and every case with
    its status (pending, done or error, from the rows present), one case per line, atomically.
    Write it before running anything, with all the cases (``--limit`` limits what runs, not
    the manifest). Raises ManifestError, writing nothing, when the folder's manifest holds a
    case of the same id with another digest, or other measurements: that folder holds another
    sweep's results; give a new output folder."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / MANIFEST_FILE
    ids = [c.id for c in cases]
    if len(set(ids)) != len(ids):
        dup = next(i for n, i in enumerate(ids) if i in ids[:n])
        raise ValueError(f"case id {dup} is listed twice")
    if path.exists():
        old = read_manifest(out)
        digests = {c.id: c.digest for c in old.cases}
        for c in cases:
            if digests.get(c.id, c.digest) != c.digest:
                raise ManifestError(f"{path}: case {c.id} is already there and plays something "
                                    "else (the sweep file changed): use a new output folder")
        keep_old, keep_new = old.header.get("measurements"), spec and spec.measurements.keep
        if keep_old is not None and keep_new and list(keep_new) != keep_old:
            raise ManifestError(f"{path}: its rows keep {keep_old}, this sweep {list(keep_new)}: "
                                "use a new output folder")
    head = json.dumps(_header(spec, len(cases)), allow_nan=False)
    lines = [json.dumps({**c.model_dump(mode="json"),
                         "status": _status(read_row(out, c.id), c)}, allow_nan=False)
             for c in cases]
    text = head[:-1] + ', "cases": [\n' + ",\n".join(lines) + "\n]}\n"
    write_text_atomic(path, text)
    return path


def read_manifest(out_dir: str | Path) -> Manifest:
    """Read ``OUT/manifest.json`` back; raises ManifestError naming the file when it is
    missing, not JSON, of another format or holds an invalid case."""
    path = Path(out_dir) / MANIFEST_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ManifestError(f"{path}: cannot read: {err.strerror}") from None
    except ValueError as err:
        raise ManifestError(f"{path}: not a JSON manifest: {err}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ManifestError(f"{path}: not a sweep manifest of format {FORMAT} (got {got!r})")
    cases, status = [], {}
    for i, entry in enumerate(data.get("cases") or []):
        entry = dict(entry)
        st = entry.pop("status", "pending")
        try:
            case = Case.model_validate(entry)
        except ValidationError as err:
            raise ManifestError(f"{path}: cases[{i}]: {err.errors()[0]['msg']}") from None
        cases.append(case)
        status[case.id] = st if st in STATUSES else "pending"
    header = {k: v for k, v in data.items() if k != "cases"}
    return Manifest(header, cases, status)


__all__ = ["Case", "FORMAT", "MANIFEST_FILE", "Manifest", "ManifestError", "ROWS_DIR",
           "STATUSES", "case_id", "expand", "first", "make_case", "mark_done", "pending",
           "read_manifest", "read_row", "write_manifest", "write_text_atomic"]
