"""Growing runs: extending a run folder by tuners, plants, seeds or controller families, and merging two run folders.

A case's result depends only on its key and the experiment's settings (its
random streams come from :mod:`bench.experiment.seeding`, keyed by the root seed and the
case's own names and seed number), so a case added to a run is the case a run
from scratch would compute, and two runs of the same settings hold
interchangeable cases. Growing never rewrites a stored case: extending only
adds cases, merging copies both folders' case files byte for byte.

The *axes* of an experiment are what growth may change: its tuners, plants,
objectives (merge only), seeds and controller families; a merge unions the
search boxes of its plants (a plant both runs hold has one box). Every other setting must
be equal; a difference is refused in one line naming the first differing field.
A run without a ``controllers`` axis (each tuner on its own family) that gains a
family lists its tuners' own families first (:func:`explicit_controllers`), so each
stored case stays a case of the grown run.
"""

from __future__ import annotations

import contextlib
import json
import shlex
from collections.abc import Sequence
from pathlib import Path

from bench.model import atomic

from bench.experiment import provenance, run_folder
from bench.model.errors import UsageError, shown_path

# the fields an extension or a merge may change; the rest must match
AXES = ("tuners", "plants", "objectives", "seeds", "first_seed", "controllers")
EXTENSION_AXES = ("tuners", "plants", "seeds", "controllers")


def short(value) -> str:
    """A setting's value in one short line."""
    text = json.dumps(value, sort_keys=True, default=str)
    return text if len(text) <= 80 else text[:77] + "..."


def first_difference(a, b, *, skip=()) -> tuple[str, object, object] | None:
    """The first field (in the Experiment's order) where ``a`` and ``b`` differ: (field, a's value, b's value)."""
    from bench.experiment.runner import EXECUTION_FIELDS

    da = a.model_dump(mode="json", exclude=EXECUTION_FIELDS)
    db = b.model_dump(mode="json", exclude=EXECUTION_FIELDS)
    for field in da:
        if field not in skip and da[field] != db[field]:
            return field, da[field], db[field]
    return None


def difference_text(diff: tuple[str, object, object], a: str, b: str) -> str:
    """``field: VALUE (a), VALUE (b)``."""
    field, va, vb = diff
    return f"{field}: {short(va)} ({a}), {short(vb)} ({b})"


def stored_experiment(out: Path, what: str):
    """The experiment of run folder ``out`` and its marker; one UsageError (starting with ``what``) if it has none."""
    from bench.experiment.config import parse_experiment, read_toml
    from bench.experiment.runner import experiment_digest

    marker = run_folder.read_marker(out)
    config = out / "config.toml"
    if not config.is_file():
        raise UsageError(f"{what} {out}: no config.toml there")
    stored = parse_experiment(read_toml(config))
    if not run_folder.holds_experiment(marker, experiment_digest(stored)):
        raise UsageError(f"{what} {out}: config.toml there was changed after the run started and no longer "
                         f"describes its stored cases; restore it, or start a new run")  # fmt: skip
    return stored, marker


# --------------------------------------------------------------------------- extending


def explicit_controllers(controllers: list[str] | None, tuners: list[str]) -> list[str]:
    """The families of an experiment: its ``controllers``, or (left out) the own families of its ``tuners``, in order."""
    from bench.experiment.runner import own_family

    return list(controllers) if controllers else list(dict.fromkeys(own_family(t) for t in tuners))


def extended_data(data: dict, *, tuners: list[str], plants: list[str], seeds: int, controllers: Sequence[str] = (),
                  where: str = "the run") -> dict:  # fmt: skip
    """The experiment ``data`` (a run folder's ``config.toml``, or the config given with it) with tuners, plants, seeds
    and controller families appended.

    A tuner, plant or family ``data`` already has is a UsageError naming ``where`` it is: nothing would be added.
    """
    from bench.model.registry import make_plant
    from bench.experiment.suite import expand

    data = dict(data)
    have = [t if isinstance(t, str) else t.get("name") for t in data.get("tuners", [])]
    for name in tuners:
        if name in have:
            raise UsageError(f"--add-tuners: {name!r} is already in {where}")
    have_plants = [make_plant(p).spec for p in data.get("plants", [])]
    for spec in plants:
        for one in expand(spec):
            if make_plant(one).spec in have_plants:
                raise UsageError(f"--add-plants: {one!r} is already in {where}")
    if controllers:
        have_families = explicit_controllers(data.get("controllers"), have)
        for family in controllers:
            if family in have_families:
                raise UsageError(f"--add-controllers: {family!r} is already in {where}")
        data["controllers"] = [*have_families, *controllers]
    data["tuners"] = [*data.get("tuners", []), *tuners]
    data["plants"] = [*data.get("plants", []), *plants]
    data["seeds"] = data.get("seeds", 20) + seeds
    return data


def check_extension(stored, exp, out: Path) -> None:
    """Refuse (one line) unless ``exp`` is ``stored`` with tuners, plants, seeds or controller families appended (an
    added plant with its search box, when the config grown from gives it one)."""
    from bench.experiment.runner import EXECUTION_FIELDS

    diff = first_difference(stored, exp, skip=(*EXTENSION_AXES, "boxes"))
    old, new = stored.model_dump(mode="json", exclude=EXECUTION_FIELDS), exp.model_dump(mode="json", exclude=EXECUTION_FIELDS)
    fields = ["tuners", "plants"]
    if stored.controllers is not None or exp.controllers is not None:  # both lists: a family axis that grows
        fields.append("controllers")
        old["controllers"] = explicit_controllers(stored.controllers, [t.name for t in stored.tuners])
        new["controllers"] = explicit_controllers(exp.controllers, [t.name for t in exp.tuners])
    for field in fields:
        if diff is None and new[field][: len(old[field])] != old[field]:
            diff = (field, old[field], new[field])
    if diff is None and {spec: box for spec, box in new["boxes"].items() if spec in old["plants"]} != old["boxes"]:
        diff = ("boxes", old["boxes"], new["boxes"])  # the run's plants keep their boxes
    if diff is None and exp.seeds < stored.seeds:
        diff = ("seeds", stored.seeds, exp.seeds)
    if diff is not None:
        raise UsageError(f"--resume {out}: the extended experiment differs from the one stored there in more than "
                         f"its added cases ({difference_text(diff, 'stored', 'asked')})")  # fmt: skip


# --------------------------------------------------------------------------- merging


def union(first: list, second: list) -> list:
    """The items of ``first``, then those of ``second`` not in it."""
    return [*first, *(item for item in second if item not in first)]


def merged_boxes(ea, eb, a: Path, b: Path) -> dict:
    """The search boxes of a merged run: each plant's from the run that holds it; a plant both hold must have the
    same box in both (the same ``boxes`` entry, or its default in both), or the merge is refused."""
    for spec in dict.fromkeys(ea.plants):
        if spec in eb.plants and ea.boxes.get(spec) != eb.boxes.get(spec):
            mine, theirs = (short(e.boxes[spec]) if spec in e.boxes else "the plant's own" for e in (ea, eb))
            raise UsageError(f"merge: plant {spec!r} has another search box in {b} ({theirs}) than in {a} ({mine})")
    return {**ea.boxes, **eb.boxes}


def merged_experiment(ea, eb, a: Path, b: Path):
    """The experiment whose cases are the union of ``ea``'s and ``eb``'s, or a one-line refusal."""
    diff = first_difference(ea, eb, skip=(*AXES, "boxes"))
    if diff is not None:
        raise UsageError(f"merge: {a} and {b} are runs of different settings ({difference_text(diff, a.name, b.name)})")
    params = {e.name: e for e in ea.tuners}
    for entry in eb.tuners:
        if entry.name in params and params[entry.name] != entry:
            raise UsageError(f"merge: tuner {entry.name!r} has other parameters in {b} ({short(entry.params)}) than in "
                             f"{a} ({short(params[entry.name].params)})")  # fmt: skip
    sa, sb = ea.seed_numbers(), eb.seed_numbers()
    if max(sa.start, sb.start) > min(sa.stop, sb.stop):
        raise UsageError(f"merge: the seeds {sa.start}-{sa.stop - 1} ({a}) and {sb.start}-{sb.stop - 1} ({b}) leave a gap; "
                         "a merged run holds consecutive seeds")  # fmt: skip
    first = min(sa.start, sb.start)
    controllers = None
    if ea.controllers is not None or eb.controllers is not None:
        controllers = union(*(explicit_controllers(e.controllers, [t.name for t in e.tuners]) for e in (ea, eb)))
    return ea.model_copy(update={
        "tuners": union(ea.tuners, eb.tuners), "plants": union(ea.plants, eb.plants), "controllers": controllers,
        "objectives": union(ea.objectives, eb.objectives), "first_seed": first, "boxes": merged_boxes(ea, eb, a, b),
        "seeds": max(sa.stop, sb.stop) - first,
    })  # fmt: skip


def result_differences(one: tuple, other: tuple) -> list[str]:
    """The columns in which two results ``(row, history)`` of a case differ, timing and provenance aside (other code
    may compute the same result: ``--allow-code-change``), and an error row's traceback (it names the files of the
    checkout that ran it); ``history`` last when the histories differ."""
    import numpy as np

    from bench.experiment.runner import TIMING_COLUMNS

    (ra, ha), (rb, hb) = one, other
    ignored = {*TIMING_COLUMNS, *provenance.ROW_COLUMNS, "traceback"}
    columns = [
        k for k in sorted({*ra, *rb} - ignored) if json.dumps(ra.get(k), sort_keys=True) != json.dumps(rb.get(k), sort_keys=True)
    ]
    return columns + ([] if np.array_equal(ha, hb) else ["history"])


def merge(a: Path, b: Path, out: Path, *, force: bool = False, allow_code_change: bool = False) -> tuple[Path, int]:
    """Merge run folders ``a`` and ``b`` into the new run folder ``out``; returns it and the number of cases it lacks.

    Each source is read under its writer's lock (on a read-only mount, a shared lock: see
    :func:`run_folder.locked`) and never changed. A case both
    hold must agree (timing aside) or the merge is refused; a stored case
    that is unusable is refused too (``tunebench run --resume`` repairs it).
    ``out`` follows the rules of a run's output folder: new or empty, or a run
    folder replaced with ``force``. When the union covers every case of the
    merged experiment, the tables are built (``tunebench merge`` then writes the
    report); otherwise ``tunebench run --resume OUT`` runs the rest.
    """
    from bench.experiment.runner import cases, expected_row_values, finish_tables, prepare_folder, says_how_to_resume

    a, b, out = Path(a), Path(b), Path(out)
    if a.resolve() == b.resolve():
        raise UsageError(f"merge: {a} and {b} are the same folder")
    for source in (a, b):
        if out.resolve() == source.resolve():
            raise UsageError(f"merge: --out {out} is one of the folders merged; give a new folder")
        if source.resolve() in out.resolve().parents:  # a source is never changed, not even by a folder inside it
            raise UsageError(f"merge: --out {out} lies inside {source}, one of the folders merged; give a folder outside it")
    with contextlib.ExitStack() as stack:
        sources = []
        for source in (a, b):
            stack.enter_context(run_folder.locked(source, create=False, reading=True))
            sources.append(stored_experiment(source, "merge:"))
        (ea, ma), (eb, mb) = sources
        exp = merged_experiment(ea, eb, a, b)
        code = union(run_folder.marker_code(ma), run_folder.marker_code(mb))
        if len(code) > 1 and not allow_code_change:
            raise UsageError(f"merge: the runs were computed by different code ({' and '.join(code)}); "
                             "add --allow-code-change to merge them anyway")  # fmt: skip
        held = [(source, e, set(cases(e))) for source, e in ((a, ea), (b, eb))]
        found: dict = {}
        for case in cases(exp):
            results = []
            for source, e, keys in held:
                if case not in keys:
                    continue
                try:
                    stored = run_folder.read_case(source / run_folder.CASES_DIR, case, expected_row_values(e))
                except run_folder.UnusableCase as exc:
                    raise UsageError(
                        f"merge: {exc}; repair it first with tunebench run --resume {shlex.quote(str(source))}"
                    ) from None
                if stored is not None:
                    results.append((source, stored))
            if len(results) == 2 and (differences := result_differences(results[0][1], results[1][1])):
                raise UsageError(conflict_message(case, results, differences))
            if results:
                found[case] = results[0][0]
        stack.enter_context(run_folder.locked(out, create=True))
        prepare_folder(out, exp, force=force, resume=False, code=code, resumable=False)
        for case, source in found.items():
            for suffix in (".npy", ".json"):  # the row's file last: it is the commit of a stored case
                name = Path(case.file_name).with_suffix(suffix).name
                atomic.write_bytes(out / run_folder.CASES_DIR / name, (source / run_folder.CASES_DIR / name).read_bytes())
        missing = len(cases(exp)) - len(found)
        if missing == 0:
            copy_references(out, [a, b])
            with says_how_to_resume(out, " while writing the tables"):
                finish_tables(exp, out)
    return out, missing


def conflict_message(case, results: list, differences: list[str]) -> str:
    """The one line refusing a case two merged folders hold with different results: the columns that differ and,
    when one result is an error row, how to run it again (a retried case that succeeds agrees with the other's)."""
    (a, (row_a, _)), (b, (row_b, _)) = results
    columns = ", ".join(differences[:5]) + (f" and {len(differences) - 5} more" if len(differences) > 5 else "")
    text = (f"merge: conflicting case {case.tuner}/{case.plant}/{case.objective}/seed {case.seed}: "
            f"{shown_path(a)} and {shown_path(b)} hold different results for it ({columns} differ)")  # fmt: skip
    errors = [source for source, row in ((a, row_a), (b, row_b)) if row.get("status") == "error"]
    if len(errors) == 1:
        text += (
            f"; {shown_path(errors[0])} holds an error row: tunebench run --resume {shlex.quote(str(errors[0]))} --retry-errors"
        )
    return text


def copy_references(out: Path, sources: list[Path]) -> None:
    """Start ``out/references.parquet`` with the sources' reference rows, so the merge computes none it has."""
    import pandas as pd

    from bench.experiment.reference import BLOCK, REFERENCES_FILE, load_references

    tables = [t for t in (load_references(s) for s in sources) if t is not None]
    if tables:
        table = pd.concat(tables, ignore_index=True).drop_duplicates(subset=list(BLOCK), keep="first")
        provenance.to_parquet(table, out / REFERENCES_FILE)
