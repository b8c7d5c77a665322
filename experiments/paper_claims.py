"""The paper's claims (Chen et al. 2020, §5 and §5.1), one by one, on a sweep with several batches
per environment and noise level (experiments/paper_claims.toml).

    python experiments/paper_claims.py SWEEP [--out DIR]

SWEEP is a sweep directory or its export (experiments/export_results.py). Writes into DIR
(default ``SWEEP/claims``):

    sigma0.5/   ``bail report``'s tables and figures on the σ = 0.5 batches (DDPG σ 0.5, and the
                SAC batches, as the paper's §5): Table 1 over each environment's batches, the
                paper's Figure 2 and Figure 3 with a panel per batch
    sigma0.1/   the same on the σ = 0.1 DDPG batches: its Figure 2 is the paper's Figure 7
    claims.md   each method's figure per batch, then each claim quoted, with ours beside it

A method's figure on a batch is the mean over its seeds of the return at the last evaluation (the
paper's Table 1 takes "the performance values at one million updates"). Our conventions, not the
paper's, which does not define them: one mean *beats* another when it is higher by more than
``TIE`` (5 %) of the other's size, and *ties* it within that; BAIL is *as well or better than*
the final behaviour policy when its mean is at least the behaviour's mean less its std (the lower
edge of the band the paper's Figure 2 draws); "much lower confidence interval" compares the two
methods' std over seeds, averaged over the evaluations; "stable over training" their runs' std
over the second half of training (``bail.report.second_half``), averaged over seeds.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from bail.cli import Parser
from bail.errors import BailError, ConfigError
from bail.files import check_writable, write_text
from bail.report import Run, read_batches, read_runs, second_half, write_report

TIE = 0.05
METHODS = ("bail", "bcq", "bc", "highest", "recent", "bail-td")
LABELS = {"bail": "BAIL", "bcq": "BCQ", "bc": "BC", "highest": "Highest", "recent": "Recent", "bail-td": "BAIL-TD"}
# paper Table 1: Final-DDPG/SAC, BCQ, BAIL (means over four batches at 1 M updates), Improvement (%)
PAPER_TABLE1 = {"Hopper": (2547.7, 1468.9, 2437.5, 65.9), "Walker2d": (1742.1, 2020.2, 2496.7, 23.6),
                "HalfCheetah": (2612.4, 2449.7, 2660.0, 8.6), "Ant": (4506.0, 4315.6, 4630.7, 7.3)}


class Study:
    """The runs and batches of a sweep, by noise level: each batch's runs per method."""

    def __init__(self, runs: list[Run], batches: dict[str, dict]):
        self.runs, self.info = runs, batches
        names = list(dict.fromkeys(r.batch for r in runs))
        lacking = [b for b in names if b not in batches or "final_policy_mean" not in batches[b]]
        if lacking:
            raise ConfigError(f"batch {lacking[0]} has no batches/{lacking[0]}.json with its final behaviour policy")
        self.sigma = {b: float(batches[b].get("noise", 0.5)) if batches[b].get("agent") == "ddpg" else 0.5
                      for b in names}
        self.env = {b: next(r.env_id for r in runs if r.batch == b) for b in names}

    def batches(self, sigma: float, env: str | None = None) -> list[str]:
        """The batches of noise ``sigma`` (of environment family ``env``, e.g. "Walker2d", if given)."""
        return [b for b, s in self.sigma.items() if s == sigma and (env is None or self.env[b].startswith(env + "-"))]

    def of(self, batch: str, method: str) -> list[Run]:
        return sorted((r for r in self.runs if r.batch == batch and r.algo == method), key=lambda r: r.seed)

    def last(self, batch: str, method: str) -> float | None:
        """The method's mean over seeds of the return at the last evaluation; None without runs."""
        runs = self.of(batch, method)
        return float(np.mean([r.returns[-1] for r in runs])) if runs else None

    def spread(self, batch: str, method: str) -> float | None:
        """The std over seeds of the method's returns, averaged over the evaluations all seeds have."""
        runs = self.of(batch, method)
        if len(runs) < 2:
            return None
        n = min(len(r.returns) for r in runs)
        return float(np.mean(np.std([r.returns[:n] for r in runs], axis=0)))

    def swing(self, batch: str, method: str) -> float | None:
        """The runs' std over the second half of training, averaged over seeds."""
        runs = self.of(batch, method)
        return float(np.mean([second_half(r.updates, r.returns)[1] for r in runs])) if runs else None

    def behaviour(self, batch: str) -> tuple[float, float]:
        return float(self.info[batch]["final_policy_mean"]), float(self.info[batch]["final_policy_std"])


def outcome(x: float, y: float) -> str:
    """``beats``, ``ties`` or ``trails``: x against y, a tie within ``TIE`` of |y|."""
    if abs(x - y) <= TIE * abs(y):
        return "ties"
    return "beats" if x > y else "trails"


def gain(x: float, y: float) -> str:
    return f"{100 * (x - y) / abs(y):+.1f} %" if y else "—"


def short(batch: str) -> str:
    return batch.replace("-ddpg-", " ").replace("-sac-", " SAC ").replace("sigma", "σ")


def pairwise(study: Study, batches: list[str], x: str, y: str) -> tuple[dict[str, str], str]:
    """Each batch with both methods' runs → x's outcome against y, and a line of the margins."""
    found, parts = {}, []
    for b in batches:
        vx, vy = study.last(b, x), study.last(b, y)
        if vx is None or vy is None:
            parts.append(f"{short(b)} not run")
            continue
        found[b] = outcome(vx, vy)
        parts.append(f"{short(b)} {gain(vx, vy)} ({found[b]})")
    return found, "; ".join(parts) or "no batch"


def count(found: dict[str, str], what: str = "beats") -> tuple[int, int]:
    return sum(v == what for v in found.values()), len(found)


def verdict(holds: bool | None) -> str:
    if holds is None:
        return "**not decided**: not every batch it needs has the runs"
    return "**holds**" if holds else "**does not hold**"


def almost_all(k: int, n: int) -> bool:
    """At most one exception, and fewer than a quarter of the ``n`` (so none of three or fewer)."""
    return n - k <= min(1, n // 4)


def against_bcq(study: Study, sigma: float, envs: tuple[str, ...]) -> tuple[str, bool | None]:
    """BAIL against BCQ on every batch of ``envs`` at ``sigma``: the margins and whether BAIL beats it on all."""
    found, lines = {}, []
    for env in envs:
        f, line = pairwise(study, study.batches(sigma, env), "bail", "bcq")
        found.update(f)
        lines.append(f"{env}: {line}")
    k, n = count(found)
    return f"BAIL beats BCQ on {k} of {n} batches. " + ". ".join(lines) + ".", (k == n) if n else None


def claim_half(study: Study) -> tuple[str, bool | None]:
    found, line = pairwise(study, study.batches(0.5, "HalfCheetah"), "bail", "bcq")
    k, n = count(found)
    return f"BAIL beats BCQ on {k} of {n} HalfCheetah batches (the paper: 2 of 4): {line}.", (2 * k == n) if n else None


def lower(study: Study, figure: Callable[[str, str], float | None], what: str, sigma: float) -> tuple[str, bool | None]:
    """Where BAIL's ``figure`` is below BCQ's, on the batches at ``sigma`` with both."""
    parts, below = [], 0
    pairs = [(b, figure(b, "bail"), figure(b, "bcq")) for b in study.batches(sigma)]
    pairs = [(b, x, y) for b, x, y in pairs if x is not None and y is not None]
    for b, x, y in pairs:
        below += x < y
        parts.append(f"{short(b)} {x:.1f} against {y:.1f}")
    n = len(pairs)
    return (f"BAIL's {what} is below BCQ's on {below} of {n} batches: {'; '.join(parts) or 'no batch'}.",
            almost_all(below, n) if n else None)


def against_behaviour(study: Study, sigma: float) -> tuple[int, int, str]:
    """On how many batches at ``sigma`` BAIL's mean is at least the final behaviour's mean less its std."""
    parts, good, n = [], 0, 0
    for b in study.batches(sigma):
        x = study.last(b, "bail")
        if x is None:
            continue
        mean, std = study.behaviour(b)
        n += 1
        good += x >= mean - std
        parts.append(f"{short(b)} {x:.1f} against {mean:.1f} ± {std:.1f}")
    return good, n, "; ".join(parts) or "no batch"


def env_means(study: Study, sigma: float) -> dict[str, tuple[float, float, float]]:
    """Per environment family with both methods on all its batches: the means over batches of
    BAIL's and BCQ's figures and of the final behaviour (Table 1's averaging)."""
    out = {}
    for env in PAPER_TABLE1:
        bs = study.batches(sigma, env)
        vals = [(study.last(b, "bail"), study.last(b, "bcq"), study.behaviour(b)[0]) for b in bs]
        if vals and all(x is not None and y is not None for x, y, _ in vals):
            out[env] = tuple(float(np.mean(v)) for v in zip(*vals))
    return out


def claim_table1(study: Study) -> tuple[str, bool | None]:
    means = env_means(study, 0.5)
    parts = [f"{env} {gain(x, y)} (paper {PAPER_TABLE1[env][3]:+.1f} %)" for env, (x, y, _) in means.items()]
    ok = all(outcome(x, y) == "beats" for x, y, _ in means.values())
    return (f"Averaged over each environment's batches, BAIL against BCQ: {'; '.join(parts) or 'no environment'}.",
            ok if len(means) == len(PAPER_TABLE1) else None)


def claim_table1_behaviour(study: Study) -> tuple[str, bool | None]:
    means = env_means(study, 0.5)
    k = sum(outcome(x, b) == "beats" for x, _, b in means.values())
    parts = [f"{env} {x:.1f} against {b:.1f}" for env, (x, _, b) in means.items()]
    return (f"BAIL beats the final behaviour policy in {k} of {len(means)} environments: "
            f"{'; '.join(parts) or 'no environment'}.",
            (k >= 3) if len(means) == len(PAPER_TABLE1) else None)


def claim_naive(study: Study) -> tuple[str, bool | None]:
    """§5.1: the upper envelope against Highest and Recent, per environment."""
    lines, all_hopper = [], None
    for env in PAPER_TABLE1:
        bs = study.batches(0.5, env)
        high, line_h = pairwise(study, bs, "bail", "highest")
        recent, line_r = pairwise(study, bs, "bail", "recent")
        both = [b for b in high if b in recent]
        wins = sum(high[b] == "beats" and recent[b] == "beats" for b in both)
        if env == "Hopper" and both:
            all_hopper = wins == len(both)
        if both:
            lines.append(f"{env}: BAIL beats both on {wins} of {len(both)} batches (against Highest: {line_h}; "
                         f"against Recent: {line_r})")
    return (". ".join(lines or ["No batch has the runs"]) + ". The verdict is on Hopper's \"all four batches\".",
            all_hopper)


def claim_low_noise(study: Study) -> tuple[str, bool | None]:
    text, holds = against_bcq(study, 0.1, ("Hopper", "Walker2d"))
    good, n, line = against_behaviour(study, 0.1)
    return (f"{text} BAIL is as well or better than the final behaviour on {good} of {n} σ 0.1 batches "
            f"(the paper: half; the verdict asks both parts, the second on at least half): {line}.",
            None if holds is None or not n else holds and 2 * good >= n)


def claim_low_noise_cheetah(study: Study) -> tuple[str, bool | None]:
    found, line = pairwise(study, study.batches(0.1, "HalfCheetah"), "bcq", "bail")
    k, n = count(found)
    return (f"BCQ beats BAIL on {k} of {n} σ 0.1 HalfCheetah batches (the paper: 3 of 4): {line}.",
            (k > n / 2) if n else None)


def claim_behaviour(study: Study) -> tuple[str, bool | None]:
    good, n, line = against_behaviour(study, 0.5)
    return f"On {good} of {n} batches: {line}.", almost_all(good, n) if n else None


CLAIMS = (  # (title, the paper's sentence, its evaluation)
    ("BAIL against BCQ on Hopper, Walker and Ant (§5)",
     "For Hopper, Walker and Ant, BAIL always beats BCQ usually by a wide margin.",
     lambda s: against_bcq(s, 0.5, ("Hopper", "Walker2d", "Ant"))),
    ("BAIL against BCQ on HalfCheetah (§5)",
     "For HalfCheetah, BAIL does better than BCQ for half of the batches.",
     claim_half),
    ("The spread over seeds (§5, Figure 2)",
     "In almost all of the curves, BAIL has a much lower confidence interval than BCQ.",
     lambda s: lower(s, s.spread, "std over seeds (averaged over the evaluations)", 0.5)),
    ("Stability over training (§5)",
     "Perhaps more importantly, BAIL's performance is stable over training, whereas BCQ can vary dramatically.",
     lambda s: lower(s, s.swing, "std over the second half of training (averaged over seeds)", 0.5)),
    ("BAIL against the final behaviour policy (§5)",
     "Importantly, BAIL also performs as well or better than the Final-DDPG/SAC policy in all but of the 16 "
     "batches.",
     claim_behaviour),
    ("Table 1: BAIL against BCQ (§5)",
     "Table 1 shows that BAIL's performance is better than that of BCQ for all four environments, with a 66% and "
     "23% average improvement for Hopper and Walker, respectively.",
     claim_table1),
    ("Table 1: BAIL against the final behaviour policy (§5)",
     "BAIL also beats the Final-DDPG/SAC policies in three of the environments, and has significantly lower "
     "variance.",
     claim_table1_behaviour),
    ("The naive selections (§5.1, Figure 3)",
     "for Hopper, the upper envelope wins for all four batches by a wide margin; for Walker the upper-envelope "
     "approach wins by a wide margin for two batches, and ties Highest Returns for one batch; and for Ant, the "
     "upper-envelope approach wins for three batches and ties the other two approaches for the other batch.",
     claim_naive),
    ("σ = 0.1: Hopper and Walker (§5, appendix C.3, Figure 7)",
     "For this low noise level 0.1, BAIL continues to beat BCQ by a wide margin for Hopper and Walker, and "
     "continues to beat Final-DDPG for half of the batches.",
     claim_low_noise),
    ("σ = 0.1: HalfCheetah (§5, appendix C.3, Figure 7)",
     "However, in the low noise case for HalfCheetah, BCQ beats BAIL for 3 of the 4 batches.",
     claim_low_noise_cheetah),
)


def batch_table(study: Study) -> str:
    methods = [m for m in METHODS if any(r.algo == m for r in study.runs)]
    rows = ["| batch | final behaviour | " + " | ".join(LABELS[m] for m in methods) + " |",
            "|---|---|" + "---|" * len(methods)]
    for sigma in (0.5, 0.1):
        for b in study.batches(sigma):
            mean, std = study.behaviour(b)
            cells = []
            for m in methods:
                runs = study.of(b, m)
                cells.append("—" if not runs else f"{study.last(b, m):.1f} ({len(runs)})")
            rows.append(f"| {short(b)} | {mean:.1f} ± {std:.1f} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


def table1_beside_paper(study: Study) -> str:
    """Table 1's means beside the paper's, per environment whose σ 0.5 batches all have both methods."""
    rows = ["| environment | paper: final behaviour | BCQ | BAIL | improvement | ours: final behaviour | BCQ | BAIL "
            "| improvement |", "|---|---|---|---|---|---|---|---|---|"]
    for env, (bail, bcq, behaviour) in env_means(study, 0.5).items():
        p = PAPER_TABLE1[env]
        rows.append(f"| {env} | {p[0]:.1f} | {p[1]:.1f} | {p[2]:.1f} | {p[3]:+.1f} % | {behaviour:.1f} | {bcq:.1f} "
                    f"| {bail:.1f} | {gain(bail, bcq)} |")
    return "\n".join(rows) + "\n"


def claims_md(study: Study) -> str:
    parts = ["# The paper's claims, one by one\n\n"
             "Each method's return at the last evaluation, mean over training seeds (the number of seeds in "
             "parentheses); the final behaviour policy is the mean ± std of its evaluations over the last 10 % "
             f"of collection. A mean beats another when it is higher by more than {100 * TIE:.0f} % of the "
             "other's size, and ties it within that (our threshold).\n\n", batch_table(study),
             "\nTable 1 beside the paper's (v2 tasks, four batches, five seeds, 1 M updates): the means over each "
             "environment's σ 0.5 batches.\n\n", table1_beside_paper(study)]
    for i, (title, quote, evaluate) in enumerate(CLAIMS, 1):
        text, holds = evaluate(study)
        parts.append(f"\n## {i}. {title}\n\n> \"{quote}\"\n\n{text} {verdict(holds)}.\n")
    return "".join(parts)


def write_claims(sweep: Path, out: Path) -> list[Path]:
    """Write the two reports and claims.md; returns the files written."""
    check_writable(out, directory=True)
    runs, batches = read_runs(sweep), read_batches(sweep)
    if not runs:
        raise ConfigError(f"{sweep}: no finished runs under {sweep / 'runs'}")
    study = Study(runs, batches)
    written = []
    for sigma in (0.5, 0.1):
        chosen = set(study.batches(sigma))
        if chosen:
            (out / f"sigma{sigma}").mkdir(parents=True, exist_ok=True)
            written += write_report([r for r in runs if r.batch in chosen], batches, list(METHODS),
                                    f"σ = {sigma} batches", out / f"sigma{sigma}")
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "claims.md", claims_md(study))
    return [*written, out / "claims.md"]


def main() -> None:
    parser = Parser(prog="paper_claims", description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep", type=Path, help="sweep directory or its export")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default SWEEP/claims)")
    args = parser.parse_args()
    try:
        if not args.sweep.is_dir():
            raise ConfigError(f"{args.sweep}: not a directory")
        for path in write_claims(args.sweep, args.out or args.sweep / "claims"):
            print(path)
    except BailError as e:
        parser.exit(2, f"paper_claims: {e}\n")


if __name__ == "__main__":
    main()
