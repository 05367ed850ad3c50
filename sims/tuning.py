"""Controller tuning: an Optuna study over a sim's scenario fields, every candidate
evaluated as a campaign of K seeds, and the best checked on seeds the study never saw.

A candidate is the space's base scenario (``sims.tuning_space``) with the study's
suggested values; its figure is the aggregate of a campaign (``sims.campaign``) of K
trials with the study's campaign seed, so every candidate meets the same K trial
scenarios (common random numbers) and differs only by its parameters. The study lives in
an Optuna storage (default ``sqlite:///DIR/study.db``): the same command on the same DIR
resumes it, and several ``uvms tune`` processes on one storage share it (on one machine
the count of candidates is exact: asking is serialised by a lock file in DIR). Candidate
n's suggestions come from a sampler seeded with (seed, the number of candidates finished
or running before it; a dropped one is not counted), so an interrupted study resumed
suggests what an uninterrupted one would.
DIR also gets ``candidates/N/`` (each candidate's campaign), ``best.yaml``,
``trials.csv``, the plots, ``report.md`` and, with ``validate``, ``validation/`` and
``validation.json`` (sims.tuning_report). Not for: the space file's format
(``sims.tuning_space``).
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

import numpy as np

from sims.campaign import dask_client, run_campaign
from sims.catalog import sim as sim_named
from sims.outputs import prepare_output_dir, yaml_dump
from sims.tuning_space import load_space, metric_value, overrides
from uvms.errors import ConfigError

VALIDATION_SEED_OFFSET = 1_000_003  # validation campaigns' seed: the study's plus this
BOOTSTRAP_RESAMPLES = 2000


@contextlib.contextmanager
def _locked(path: Path):
    import fcntl

    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _constraints(trial) -> list:
    return trial.user_attrs.get("constraints", [])


def _violations(space, summary, base: dict) -> dict:
    """Each constraint's violation (<= 0: it holds) by name, as Optuna's constraints take
    them; a ratio bound against the base scenario's value on the study's seeds (``base``)."""
    out = {}
    for c in space.constraints:
        v = metric_value(summary, c.metric)
        ref = metric_value(base, c.metric)
        for bound, limit in c._asdict().items():
            if bound == "metric" or limit is None:
                continue
            name = f"{c.metric} {bound}"
            if v is None or (bound.endswith("ratio") and not ref):
                out[name] = 1.0
            elif bound == "min":
                out[name] = float(limit - v)
            elif bound == "max":
                out[name] = float(v - limit)
            elif bound == "min_ratio":
                out[name] = float(limit - v / ref)
            else:
                out[name] = float(v / ref - limit)
    return out


def best_trial(study, space):
    """The best finished candidate that meets every constraint (several objectives: the
    feasible Pareto-optimal one best on the first objective); None when none is finished.
    When none is feasible, the least violating one, with ``feasible`` False."""
    import optuna

    done = [
        t for t in study.get_trials(deepcopy=False) if t.state == optuna.trial.TrialState.COMPLETE
    ]
    if not done:
        return None, False
    feasible = [t for t in done if all(v <= 0 for v in _constraints(t))]
    sign = 1.0 if space.objectives[0].direction == "minimize" else -1.0
    if feasible:
        if len(space.objectives) > 1:
            front = {t.number for t in study.best_trials}
            feasible = [t for t in feasible if t.number in front] or feasible
        return min(feasible, key=lambda t: (sign * t.values[0], t.number)), True
    return min(done, key=lambda t: (sum(max(0.0, v) for v in _constraints(t)), t.number)), False


def _suggest(trial, space) -> dict:
    values = {}
    for p in space.params:
        if p.kind == "choice":
            values[p.path] = trial.suggest_categorical(p.path, list(p.choices))
        elif p.kind == "int":
            values[p.path] = trial.suggest_int(p.path, int(p.low), int(p.high), log=p.log)
        else:
            values[p.path] = trial.suggest_float(p.path, float(p.low), float(p.high), log=p.log)
    return values


def candidate_scenario(spec, scenario, space, extra, base, values: dict):
    """The scenario of a candidate with parameter ``values`` (path -> value)."""
    return spec.load(scenario, [*space.set, *extra, *overrides(base, values)])


def _evaluate(study, trial, spec, space, scenario, extra, base, base_summary, seeds, seed,
              client, out, say) -> int:  # fmt: skip
    """Evaluate one asked candidate and tell the study its result; returns 1 when the
    scenario refused its values (0 otherwise). KeyboardInterrupt when interrupted."""
    import optuna

    values = _suggest(trial, space)
    try:
        sc = candidate_scenario(spec, scenario, space, extra, base, values)
    except ConfigError as e:  # a combination the scenario refuses
        trial.set_user_attr("error", str(e))
        study.tell(trial, state=optuna.trial.TrialState.FAIL)
        say(f"candidate {trial.number}: refused by the scenario: {e}")
        return 1
    where = out / "candidates" / str(trial.number)
    if space.prune and seeds >= 2:
        first = max(1, seeds // 2)
        s = run_campaign(sc, first, seed, client, out=where, keep_logs="none", plot=False).summary
        if s.get("interrupted"):
            raise KeyboardInterrupt
        v = metric_value(s, space.objectives[0].metric)
        if v is not None:
            trial.report(v, step=first)
            if trial.should_prune():
                study.tell(trial, state=optuna.trial.TrialState.PRUNED)
                say(f"candidate {trial.number}: pruned after {first} seeds ({v:.4g})")
                return 0
    s = run_campaign(sc, seeds, seed, client, out=where, keep_logs="none").summary
    if s.get("interrupted"):
        raise KeyboardInterrupt
    objective = [metric_value(s, o.metric) for o in space.objectives]
    violations = _violations(space, s, base_summary)
    trial.set_user_attr("constraints", list(violations.values()))
    for name, v in violations.items():
        trial.set_constraint(name, v)
    trial.set_user_attr("success_rate", s["success_rate"])
    if any(v is None for v in objective):
        trial.set_user_attr("error", "an objective has no value (no trial had it)")
        study.tell(trial, state=optuna.trial.TrialState.FAIL)
        return 0
    study.tell(trial, objective)
    say(f"candidate {trial.number}: " + ", ".join(
        f"{o.metric} {v:.4g}" for o, v in zip(space.objectives, objective, strict=True)
    ) + f"; success {s['success_rate']:.2f}")  # fmt: skip
    return 0


def tune(
    sim: str,
    space_path,
    trials: int,
    seeds: int,
    out,
    *,
    seed: int = 0,
    scenario=None,
    extra=(),
    storage: str | None = None,
    study_name: str | None = None,
    client=None,
    workers: int | None = None,
    scheduler: str | None = None,
    validate: int = 0,
    validate_set=(),
    progress=None,
) -> dict:
    """Run (or resume) a study of ``trials`` candidates of ``seeds`` trials each; returns
    the report (as DIR/report.json). ``scenario`` and ``extra`` (``--set`` overrides) make
    the base scenario with the space's ``set``; ``validate`` M > 0 reruns the best and the
    base on M trials of another campaign seed and compares them (sims.tuning_report), both
    with the ``validate_set`` overrides (for example the scanner in place of the truth)."""
    import optuna

    from sims.tuning_report import compare, write_outputs

    say = progress or (lambda text: None)
    spec = sim_named(sim)
    if trials < 1 or seeds < 1:
        raise ConfigError(f"--trials and --seeds must be at least 1, got {trials} and {seeds}")
    if validate < 0:
        raise ConfigError(f"--validate must be >= 0, got {validate}")
    space, base = load_space(space_path, sim, scenario, list(extra))
    out = prepare_output_dir(out)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = storage or f"sqlite:///{(out / 'study.db').resolve()}"
    name = study_name or f"{sim}-{space.path.stem}"
    record = {"sim": sim, "space": space.text, "seed": int(seed), "seeds": int(seeds),
              "scenario": yaml_dump(base)}  # fmt: skip
    pruner = optuna.pruners.MedianPruner(n_startup_trials=4) if space.prune else None
    directions = [o.direction for o in space.objectives]
    with _locked(out / "study.lock"):
        try:
            study = optuna.create_study(
                storage=storage, study_name=name, directions=directions, pruner=pruner,
                load_if_exists=True,
            )  # fmt: skip
        except ValueError as e:
            raise ConfigError(f"study {name!r} in {storage}: {e}") from e
        old = study.user_attrs.get("uvms")
        if old is None:
            study.set_user_attr("uvms", record)
        elif old != record:
            changed = [k for k in record if old.get(k) != record[k]]
            raise ConfigError(
                f"study {name!r} in {storage} was made with another {', '.join(changed)}; "
                "use another --out, --storage or --study-name"
            )
    live = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED,
            optuna.trial.TrialState.RUNNING)  # fmt: skip
    interrupted, refused = False, 0
    t0 = time.perf_counter()
    with dask_client(client, scheduler, workers, False) as c:
        base_summary = study.user_attrs.get("base")
        if base_summary is None:  # the reference: the base scenario on the study's seeds
            say(f"the base scenario on the study's {seeds} seeds (the reference)")
            base_summary = run_campaign(
                base, seeds, seed, c, out=out / "base", keep_logs="none"
            ).summary
            interrupted = bool(base_summary.get("interrupted"))
            base_summary = json.loads(json.dumps(base_summary, default=_plain))
            if not interrupted:
                study.set_user_attr("base", base_summary)
        while not interrupted:
            trial = None
            try:
                with _locked(out / "study.lock"):
                    known = study.get_trials(deepcopy=False)
                    if sum(t.state in live for t in known) >= trials:
                        break
                    finished = sum(t.state in live[:2] for t in known)
                    study.sampler = optuna.samplers.TPESampler(
                        seed=int(seed) * 1_000_003 + finished
                    )
                    trial = study.ask()
                refused += _evaluate(study, trial, spec, space, scenario, extra, base,
                                     base_summary, seeds, seed, c, out, say)  # fmt: skip
            except KeyboardInterrupt:
                interrupted = True
                if trial is not None:
                    study.tell(trial, state=optuna.trial.TrialState.FAIL, skip_if_finished=True)
                say("interrupted: the study is kept; the same command resumes it")
            if refused > 3 * trials:
                raise ConfigError(f"{space.path}: the scenario refuses most of the space")
        best, feasible = best_trial(study, space)
        validation = None
        if validate and best is not None and not interrupted:
            vseed = int(seed) + VALIDATION_SEED_OFFSET
            say(f"validating the best (candidate {best.number}) and the base on {validate} "
                f"fresh trials (campaign seed {vseed})")  # fmt: skip
            vextra = [*extra, *validate_set]
            best_sc = candidate_scenario(spec, scenario, space, vextra, base, best.params)
            base_sc = spec.load(scenario, [*space.set, *vextra])
            runs = {}
            for label, sc in (("base", base_sc), ("best", best_sc)):
                runs[label] = run_campaign(
                    sc, validate, vseed, c, out=out / "validation" / label, keep_logs="failures"
                )
                if runs[label].summary.get("interrupted"):
                    interrupted = True
                    say("interrupted: the validation stops; the same command finishes it")
                    break
            if not interrupted:
                validation = compare(spec, space, runs["base"], runs["best"], BOOTSTRAP_RESAMPLES)
                validation["seed"] = vseed
                validation["set"] = list(validate_set)
                (out / "validation.json").write_text(json.dumps(validation, indent=2) + "\n")
    report = write_outputs(out, study, space, spec, base, best, feasible, validation)
    report["reference"] = {
        o.metric: metric_value(base_summary, o.metric) for o in space.objectives
    } | {"success_rate": base_summary.get("success_rate")}
    report.update({"interrupted": interrupted, "storage": storage, "study_name": name,
                   "wall_time_s": time.perf_counter() - t0})  # fmt: skip
    (out / "report.json").write_text(json.dumps(report, indent=2, default=_plain) + "\n")
    return report


def _plain(x):
    return np.asarray(x).tolist()
