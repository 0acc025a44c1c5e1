"""The study runs kept under docs/study-runs/: their tables follow from their own flights.

The README's and docs/studies.md's figures for these runs are read off table1.csv and
comparisons.csv; this recomputes both from flights.csv with the study's own statistics
(`pipeline.stats`, the same fixed bootstrap seed), so a kept table that did not come from the
kept flights fails here."""

import csv
from collections import defaultdict
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from pipeline import stats
from pipeline.closed_loop import level_name
from pipeline.sim.factory import build_track
from tests.conftest import analysis_script

HARDER_TRACK_RUNS = ("b7b6b793", "4486650b", "80469ebc", "fa5c217e")  # CM-VAEs, the same tracks
RUNS = sorted((Path(__file__).parents[1] / "docs" / "study-runs").glob("*/flights.csv"))


def kept_flights(runs: str) -> str:
    """The paired_studies source of kept runs: "5fcf6940+0072ada1" -> their flights.csv paths
    joined by +."""
    return "+".join(str(RUNS[0].parents[1] / run / "flights.csv") for run in runs.split("+"))


# make cautious on fa5c217e's trainings, its control, the three on new tracks; on CM-VAE seed 4
# (both track sets); on seed 5, its held-out tracks (6000), seed 5000 and seed 4000
CAUTION_RUNS = (
    "5fcf6940",
    "0072ada1",
    "e0ddd942",
    "92ef20bd",
    "ece8e51e",
    "b3131dc2",
    "0e90c006",
    "a286f485",
)
BC_RUNS = ("c8dceef7", "d0bf4546")  # BC alone on seed 5's tracks 6000 and 5000
# a286f485's trainings flown again with the first members only: eval.members=1 and 3
MEMBER_RUNS = ("0ec3f55c", "c515918e")
# the ensembles retrained with policy.nll_beta=1.0 on CM-VAE seeds 5 and 3, and seed 3's
# paper-loss study beside it (on the rebuild of fa5c217e's store)
BETA_NLL_RUNS = ("ce329ffb", "1a1e07ff", "dd3a12f2")
# the cautious model and its control on those beta = 1 ensembles, CM-VAE seeds 5 and 3
BETA_NLL_CAUTION_RUNS = ("6f6d9d1f", "67da852a")
# CM-VAE seed 6 (0173b830): the paper's loss and BC, beta = 1, the cautious model and control
SEED_6 = {"paper": "6b06b5ae", "beta": "ef02df46", "cautious": "f55b14a0"}
# policy.variance_fit=head at beta = 1 on CM-VAE seeds 6, 3 and 5: BCE-UI5, then the cautious
# model on the same ensembles; and each CM-VAE's BC (beside the paper's loss) and joint fit
VARIANCE_HEAD = ("5e854388", "44bf178e", "bb05d481")
VARIANCE_HEAD_CAUTIOUS = ("7daf59c2", "b000dbae", "f711f1b0")
VARIANCE_HEAD_CONTROL = ("21508365", "a15753e1", "9a16edcf")  # BCE-UI5-slow, in runs of its own
# the paper's loss retrained with the members initialised as nn.Linear is (7a77390), seeds 6, 3, 5
MENDED_INIT = ("5b83f8b5", "c0dfe88c", "f782cead")
MENDED_HEAD = ("6f2bfe2b", "b7a1eb80", "543d80be")  # the head fit at beta = 1 on the mended members
MENDED_HEAD_CAUTION = "9ce50133"  # the cautious model and its control on MENDED_HEAD[0] (seed 6)
TABLE1_RUNS = ("1f29474f", "2b4380db")  # the paper's levels: old members, then mended ones
BC_BY_CM_VAE = (SEED_6["paper"], "dd3a12f2", "a286f485")
# BC alone on the CM-VAEs of "The CM-VAE's learning rate annealed", seeds 0, 1 and 2: each
# cosine-annealed training's study beside its constant-rate pair's
ANNEALED_BC = ("19f8b4d4,b737dbf8", "0c1a9aa1,7c1c9a5c", "8ca9acc3,f948700d")
JOINT_FIT_BY_CM_VAE = (SEED_6["beta"], "1a1e07ff", "ce329ffb")


def test_the_study_runs_cited_are_kept_whole():
    """Every kept run has its tables; comparisons.csv wherever the study flew two models (the
    control's run flew one)."""
    cited = {
        "16cf23fa",
        *TABLE1_RUNS,
        *HARDER_TRACK_RUNS,
        *CAUTION_RUNS,
        *BC_RUNS,
        *MEMBER_RUNS,
        *BETA_NLL_RUNS,
        *BETA_NLL_CAUTION_RUNS,
        *SEED_6.values(),
        *VARIANCE_HEAD,
        *VARIANCE_HEAD_CAUTIOUS,
        *VARIANCE_HEAD_CONTROL,
        *MENDED_INIT,
        *MENDED_HEAD,
        MENDED_HEAD_CAUTION,
        *(run for pair in ANNEALED_BC for run in pair.split(",")),
    }
    assert cited <= {p.parent.name for p in RUNS}
    for flights in RUNS:
        assert (flights.parent / "table1.csv").is_file()
        models = {row["model"] for row in csv.DictReader(flights.open())}
        assert (flights.parent / "comparisons.csv").is_file() == (len(models) > 1)


@pytest.mark.parametrize("run", TABLE1_RUNS)
def test_the_issues_targets_hold_on_the_kept_table_1_runs(run):
    """The README's claim, from each kept Table 1's flights: the expert flies 32 at every
    paper level, every learned model >= 31 noise-free, BC and BCE-UI5 at least the paper's
    figures at the noisy levels and the best learned model above the authors' 28.9 / 23.1."""
    script = analysis_script("paired_studies")
    path = str(RUNS[0].parents[1] / run / "flights.csv")

    def mean(model: str, level: str) -> float:
        cells, _ = script.cells_and_flights(script.flights(path, model)[level])
        return stats.bootstrap_interval(cells).mean

    learned = ("BC", "BCE-UI1", "BCE-UI3", "BCE-UI5")
    assert [mean("expert", level) for level in ("(0,0)", "(1,2)", "(1.5,2.5)")] == [32.0] * 3
    assert all(mean(model, "(0,0)") >= 31 for model in learned)
    for level, bc, ensemble, best in (("(1,2)", 12, 20, 28.9), ("(1.5,2.5)", 7, 17, 23.1)):
        assert mean("BC", level) >= bc and mean("BCE-UI5", level) >= ensemble
        assert max(mean(model, level) for model in learned) > best


@pytest.mark.parametrize(
    "run, models, count",
    [("5fcf6940", {"expert", "BC", "BCE-UI5"}, 280), ("dd3a12f2", {"BC", "BCE-UI5"}, 240)],
    ids=["cautious-study", "rebuilt-store"],
)
def test_studies_flown_again_fly_fa5c217e_s_flights_to_the_digit(run, models, count):
    """Study 5fcf6940 retrained fa5c217e's policies (new run keys, the same weights) and flew
    the expert, BC and BCE-UI5 on the same tracks and seeds; dd3a12f2 flew BC and BCE-UI5 from
    a store rebuilt from nothing on the same CPU class. Every one of those flights is
    fa5c217e's, column by column, so the later models pair with them."""

    def rows(run: str) -> dict[tuple[str, ...], dict]:
        path = RUNS[0].parents[1] / run / "flights.csv"
        keys = ("model", "seed", "level", "track", "trial")
        return {tuple(r[k] for k in keys): r for r in csv.DictReader(path.open())}

    again, before = rows(run), rows("fa5c217e")
    flown_again = {k: r for k, r in again.items() if k[0] in models}
    assert len(flown_again) == count
    for key, row in flown_again.items():
        assert {c: v for c, v in row.items() if c != "node"} == {
            c: v for c, v in before[key].items() if c != "node"
        }, key


@pytest.mark.parametrize(
    "a, model_a, b, model_b, lines",
    [
        (
            "5fcf6940",
            "BCE-UI5-cautious",
            "0072ada1",
            "BCE-UI5-slow",
            (
                "(2,3): 30.63 - 27.80 = +2.83 [-0.67, +7.20], p 0.0230 (60 cells)",
                "(2.5,3.5): 23.38 - 23.55 = -0.17 [-3.30, +2.80], p 0.8728 (60 cells)",
            ),
        ),
        (
            "0072ada1",
            "BCE-UI5-slow",
            "5fcf6940",
            "BCE-UI5",
            (
                "(2,3): 27.80 - 27.62 = +0.18 [-0.43, +1.10], p 0.7398 (60 cells)",
                "(2.5,3.5): 23.55 - 22.38 = +1.17 [-0.80, +4.24], p 0.1122 (60 cells)",
            ),
        ),
        (
            "b3131dc2",
            "BCE-UI5-cautious",
            "c8dceef7",
            "BC",
            (
                "(2,3): 28.13 - 29.10 = -0.97 [-3.98, +2.80], p 0.4059 (60 cells)",
                "(2.5,3.5): 17.58 - 16.87 = +0.72 [-4.12, +5.57], p 0.6808 (60 cells)",
            ),
        ),
        (
            "0e90c006",
            "BCE-UI5",
            "d0bf4546",
            "BC",
            (
                "(2,3): 25.83 - 28.65 = -2.82 [-6.20, +0.70], p 0.0077 (60 cells)",
                "(2.5,3.5): 12.78 - 18.52 = -5.73 [-9.85, -2.30], p 0.0002 (60 cells)",
            ),
        ),
        (
            "0ec3f55c",
            "BCE-UI5",
            "a286f485",
            "BCE-UI5",
            (
                "(2,3): 26.20 - 26.77 = -0.57 [-3.52, +1.80], p 0.6051 (60 cells)",
                "(2.5,3.5): 20.95 - 20.20 = +0.75 [-2.62, +4.43], p 0.5721 (60 cells)",
            ),
        ),
        (
            "c515918e",
            "BCE-UI5",
            "a286f485",
            "BCE-UI5",
            (
                "(2,3): 26.53 - 26.77 = -0.23 [-2.25, +1.20], p 0.6888 (60 cells)",
                "(2.5,3.5): 20.60 - 20.20 = +0.40 [-1.73, +3.00], p 0.6463 (60 cells)",
            ),
        ),
        (
            "0ec3f55c",
            "BCE-UI5",
            "a286f485",
            "BC",
            (
                "(2,3): 26.20 - 27.90 = -1.70 [-5.78, +2.33], p 0.1922 (60 cells)",
                "(2.5,3.5): 20.95 - 24.88 = -3.93 [-8.22, -0.65], p 0.0017 (60 cells)",
            ),
        ),
        (
            "c515918e",
            "BCE-UI5",
            "a286f485",
            "BC",
            (
                "(2,3): 26.53 - 27.90 = -1.37 [-4.63, +1.75], p 0.1920 (60 cells)",
                "(2.5,3.5): 20.60 - 24.88 = -4.28 [-8.53, -0.98], p 0.0007 (60 cells)",
            ),
        ),
        (
            "0ec3f55c",
            "BCE-UI1",
            "a286f485",
            "BC",
            (
                "(2,3): 25.87 - 27.90 = -2.03 [-5.70, +1.47], p 0.0995 (60 cells)",
                "(2.5,3.5): 20.98 - 24.88 = -3.90 [-7.78, -0.93], p 0.0015 (60 cells)",
            ),
        ),
        (
            "ce329ffb",
            "BCE-UI5",
            "a286f485",
            "BCE-UI5",
            (
                "(2,3): 27.05 - 26.77 = +0.28 [-2.60, +2.97], p 0.7773 (60 cells)",
                "(2.5,3.5): 23.28 - 20.20 = +3.08 [+0.13, +6.70], p 0.0187 (60 cells)",
            ),
        ),
        (
            "ce329ffb",
            "BCE-UI5",
            "a286f485",
            "BC",
            (
                "(2,3): 27.05 - 27.90 = -0.85 [-4.40, +1.85], p 0.4476 (60 cells)",
                "(2.5,3.5): 23.28 - 24.88 = -1.60 [-5.33, +0.80], p 0.1057 (60 cells)",
            ),
        ),
        (
            "1a1e07ff",
            "BCE-UI5",
            "dd3a12f2",
            "BCE-UI5",
            (
                "(2,3): 27.85 - 27.62 = +0.23 [-0.87, +1.40], p 0.6196 (60 cells)",
                "(2.5,3.5): 23.93 - 22.38 = +1.55 [-1.83, +5.47], p 0.1422 (60 cells)",
            ),
        ),
        (
            "1a1e07ff",
            "BCE-UI5",
            "dd3a12f2",
            "BC",
            (
                "(2,3): 27.85 - 28.50 = -0.65 [-3.40, +1.13], p 0.3692 (60 cells)",
                "(2.5,3.5): 23.93 - 23.18 = +0.75 [-0.53, +3.20], p 0.2004 (60 cells)",
            ),
        ),
        (
            "ef02df46",
            "BCE-UI5",
            "6b06b5ae",
            "BCE-UI5",
            (
                "(2,3): 26.07 - 22.50 = +3.57 [+0.43, +7.32], p 0.0027 (60 cells)",
                "(2.5,3.5): 21.67 - 19.27 = +2.40 [-1.75, +6.60], p 0.0560 (60 cells)",
            ),
        ),
        (
            "ef02df46",
            "BCE-UI5",
            "6b06b5ae",
            "BC",
            (
                "(2,3): 26.07 - 30.08 = -4.02 [-8.30, -0.57], p 0.0007 (60 cells)",
                "(2.5,3.5): 21.67 - 23.53 = -1.87 [-5.00, +0.27], p 0.0290 (60 cells)",
            ),
        ),
        (
            "f55b14a0",
            "BCE-UI5-cautious",
            "6b06b5ae",
            "BC",
            (
                "(2,3): 28.20 - 30.08 = -1.88 [-5.63, +1.10], p 0.0542 (60 cells)",
                "(2.5,3.5): 22.67 - 23.53 = -0.87 [-3.23, +1.57], p 0.3029 (60 cells)",
            ),
        ),
        (
            "f55b14a0",
            "BCE-UI5-cautious",
            "ef02df46",
            "BCE-UI5",
            (
                "(2,3): 28.20 - 26.07 = +2.13 [-0.58, +5.40], p 0.0685 (60 cells)",
                "(2.5,3.5): 22.67 - 21.67 = +1.00 [-1.63, +3.83], p 0.2817 (60 cells)",
            ),
        ),
        (
            "f55b14a0",
            "BCE-UI5-slow",
            "6b06b5ae",
            "BC",
            (
                "(2,3): 26.37 - 30.08 = -3.72 [-7.48, -0.65], p 0.0010 (60 cells)",
                "(2.5,3.5): 21.38 - 23.53 = -2.15 [-6.68, +2.00], p 0.0935 (60 cells)",
            ),
        ),
        (
            MENDED_HEAD_CAUTION,
            "BCE-UI5-cautious",
            MENDED_HEAD[0],
            "BCE-UI5",
            (
                "(2,3): 27.68 - 29.15 = -1.47 [-6.22, +2.55], p 0.2044 (60 cells)",
                "(2.5,3.5): 22.20 - 23.07 = -0.87 [-4.10, +1.80], p 0.3722 (60 cells)",
            ),
        ),
        (
            MENDED_HEAD_CAUTION,
            "BCE-UI5-cautious",
            SEED_6["paper"],
            "BC",
            (
                "(2,3): 27.68 - 30.08 = -2.40 [-7.43, +1.43], p 0.0492 (60 cells)",
                "(2.5,3.5): 22.20 - 23.53 = -1.33 [-4.15, +1.40], p 0.1125 (60 cells)",
            ),
        ),
        (
            MENDED_HEAD_CAUTION,
            "BCE-UI5-slow",
            MENDED_HEAD[0],
            "BCE-UI5",
            (
                "(2,3): 29.43 - 29.15 = +0.28 [-1.70, +2.88], p 0.7513 (60 cells)",
                "(2.5,3.5): 22.32 - 23.07 = -0.75 [-4.20, +2.20], p 0.5214 (60 cells)",
            ),
        ),
        (
            MENDED_HEAD_CAUTION,
            "BCE-UI5-slow",
            SEED_6["paper"],
            "BC",
            (
                "(2,3): 29.43 - 30.08 = -0.65 [-3.63, +1.70], p 0.4716 (60 cells)",
                "(2.5,3.5): 22.32 - 23.53 = -1.22 [-5.43, +2.85], p 0.3489 (60 cells)",
            ),
        ),
    ],
    ids=[
        "cautious-slow",
        "slow-ensemble",
        "held-out-cautious-bc",
        "seed-5000-ensemble-bc",
        "one-member-five",
        "three-members-five",
        "one-member-bc",
        "three-members-bc",
        "one-member-one-sample-bc",
        "beta-nll-1-paper-loss",
        "beta-nll-1-bc",
        "seed-3-beta-nll-1-paper-loss",
        "seed-3-beta-nll-1-bc",
        "seed-6-beta-nll-1-paper-loss",
        "seed-6-beta-nll-1-bc",
        "seed-6-cautious-bc",
        "seed-6-cautious-ensemble",
        "seed-6-control-bc",
        "mended-head-cautious-ensemble",
        "mended-head-cautious-bc",
        "mended-head-control-ensemble",
        "mended-head-control-bc",
    ],
)
def test_the_paired_figures_cited_follow_from_the_kept_flights(
    a, model_a, b, model_b, lines, capsys
):
    """docs/studies.md's paired differences across kept runs that flew the same tracks and
    trainings: the cautious study and its control, the seed-5 cautious studies and BC's runs,
    and BCE-UI5 with fewer members (`eval.members`) against a286f485's five and its BC."""
    script = analysis_script("paired_studies")
    script.main(kept_flights(a), model_a, kept_flights(b), model_b)
    printed = capsys.readouterr().out
    for line in lines:
        assert line in printed


def gates_by_flight(run: str, model: str) -> dict[tuple[str, ...], int]:
    """Gates passed by each flight of a model in a kept run, keyed by (seed, level, track,
    trial): the same flight in two runs on the same tracks and trainings."""
    path = RUNS[0].parents[1] / run / "flights.csv"
    keys = ("seed", "level", "track", "trial")
    return {
        tuple(r[k] for k in keys): int(r["gates_passed"])
        for r in csv.DictReader(path.open())
        if r["model"] == model
    }


def failed_per_level(run: str, model: str) -> tuple[int, int]:
    """Flights of a model in a kept harder-track run (3 trainings x 20 tracks x 2 levels) that
    did not pass all 32 gates, at (2,3) and (2.5,3.5)."""
    gates = gates_by_flight(run, model)
    assert len(gates) == 120
    first, second = (sum(g < 32 for k, g in gates.items() if k[1] == lv) for lv in "01")
    return first, second


def test_the_ensemble_size_counts_cited_follow_from_the_kept_flights():
    """docs/studies.md's "How many members": failed flights of 60 per level, and how many of
    the 120 paired flights pass as many gates with fewer members as with five."""
    five = gates_by_flight("a286f485", "BCE-UI5")
    flown = {
        ("a286f485", "BC"): (12, 16),
        ("a286f485", "BCE-UI5"): (11, 28),
        ("c515918e", "BCE-UI5"): (14, 27),
        ("0ec3f55c", "BCE-UI5"): (13, 26),
        ("0ec3f55c", "BCE-UI1"): (14, 27),
        ("ce329ffb", "BCE-UI5"): (11, 20),
    }
    for (run, model), failed in flown.items():
        assert failed_per_level(run, model) == failed
    for run, same in (("0ec3f55c", 101), ("c515918e", 104)):
        fewer = gates_by_flight(run, "BCE-UI5")
        assert fewer.keys() == five.keys()
        assert sum(fewer[k] == five[k] for k in five) == same


def test_the_beta_nll_counts_cited_follow_from_the_kept_flights():
    """docs/studies.md's "beta-NLL at beta = 1 on a second CM-VAE training" and "A third CM-VAE
    training": failed flights of 60 per level (the cautious model and its control too), and the
    107 of 120 paired flights where beta = 1 passes as many gates as the paper's loss on seed 3."""
    for (run, model), failed in {
        ("dd3a12f2", "BC"): (9, 21),
        ("dd3a12f2", "BCE-UI5"): (10, 22),
        ("1a1e07ff", "BCE-UI5"): (10, 19),
        ("6f6d9d1f", "BCE-UI5-cautious"): (8, 22),
        ("6f6d9d1f", "BCE-UI5-slow"): (11, 19),
        ("67da852a", "BCE-UI5-cautious"): (5, 19),
        ("67da852a", "BCE-UI5-slow"): (9, 14),
        (SEED_6["paper"], "BC"): (5, 19),
        (SEED_6["paper"], "BCE-UI5"): (21, 31),
        (SEED_6["beta"], "BCE-UI5"): (15, 25),
        (SEED_6["cautious"], "BCE-UI5-cautious"): (10, 23),
        (SEED_6["cautious"], "BCE-UI5-slow"): (14, 25),
    }.items():
        assert failed_per_level(run, model) == failed
    beta, paper = gates_by_flight("1a1e07ff", "BCE-UI5"), gates_by_flight("dd3a12f2", "BCE-UI5")
    assert beta.keys() == paper.keys()
    assert sum(beta[k] == paper[k] for k in beta) == 107


def test_the_variance_head_counts_cited_follow_from_the_kept_flights():
    """docs/studies.md's "The variance kept out of the trunk": failed flights of 60 per level
    of the head fit's BCE-UI5, of the cautious model on it and of its control, CM-VAE seeds
    6, 3 and 5; of the paper's loss with the members initialised as nn.Linear is ("The
    members initialised as nn.Linear is"); and of the head fit on those members ("Table 1
    again on the mended members, then the head fit on them"), with the cautious model and its
    control on seed 6's ("The cautious model on the mended head fit")."""
    failed = {
        (VARIANCE_HEAD[0], "BCE-UI5"): (10, 18),
        (VARIANCE_HEAD[1], "BCE-UI5"): (11, 17),
        (VARIANCE_HEAD[2], "BCE-UI5"): (11, 21),
        (VARIANCE_HEAD_CAUTIOUS[0], "BCE-UI5-cautious"): (10, 24),
        (VARIANCE_HEAD_CAUTIOUS[1], "BCE-UI5-cautious"): (3, 19),
        (VARIANCE_HEAD_CAUTIOUS[2], "BCE-UI5-cautious"): (8, 19),
        (VARIANCE_HEAD_CONTROL[0], "BCE-UI5-slow"): (8, 21),
        (VARIANCE_HEAD_CONTROL[1], "BCE-UI5-slow"): (8, 17),
        (VARIANCE_HEAD_CONTROL[2], "BCE-UI5-slow"): (12, 22),
        (MENDED_INIT[0], "BCE-UI5"): (17, 27),
        (MENDED_INIT[1], "BCE-UI5"): (9, 22),
        (MENDED_INIT[2], "BCE-UI5"): (11, 22),
        (MENDED_HEAD[0], "BCE-UI5"): (8, 20),
        (MENDED_HEAD[1], "BCE-UI5"): (12, 17),
        (MENDED_HEAD[2], "BCE-UI5"): (9, 19),
        (MENDED_HEAD_CAUTION, "BCE-UI5-cautious"): (13, 27),
        (MENDED_HEAD_CAUTION, "BCE-UI5-slow"): (8, 23),
    }
    for (run, model), counts in failed.items():
        assert failed_per_level(run, model) == counts


def per_training_differences(a: dict, b: dict, level: str) -> list[float]:
    """Mean gates of a minus b in each policy training (the seed index) at one level, over the
    paired flights of two gates_by_flight maps."""
    seeds = sorted({k[0] for k in a})
    cells = [[a[k] - b[k] for k in a if k[:2] == (s, level)] for s in seeds]
    return [round(sum(c) / len(c), 2) for c in cells]


def test_the_seed_6_per_training_differences_cited_follow_from_the_kept_flights():
    """docs/studies.md's "A third CM-VAE training": the paper's loss 6.15-9.65 gates below BC
    at (2,3) in each policy training, and beta = 1 +1.9 to +4.8 / +0.6 to +4.75 above it."""
    bc, paper = (gates_by_flight(SEED_6["paper"], m) for m in ("BC", "BCE-UI5"))
    beta = gates_by_flight(SEED_6["beta"], "BCE-UI5")
    assert per_training_differences(paper, bc, "0") == [-9.65, -6.95, -6.15]
    assert per_training_differences(beta, paper, "0") == [4.0, 1.9, 4.8]
    assert per_training_differences(beta, paper, "1") == [4.75, 0.6, 1.85]


BETA_NLL_PAIRS = ["1a1e07ff,dd3a12f2", "ce329ffb,a286f485"]  # beta = 1, the paper's loss


def beside(runs: tuple[str, ...], *others: str) -> list[str]:
    """`RUN,OTHER` pairs: each cautious beta = 1 run with the run it is paired against."""
    return [f"{run},{other}" for run, other in zip(runs, others)]


def kept_pair(pair: str) -> str:
    """The paired_studies source of a cross-run pair of kept runs: "A,B" -> their flights.csv
    paths joined by `,` (a lone run stands for itself)."""
    return ",".join(kept_flights(run) for run in pair.split(","))


# the cautious beta = 1 runs of CM-VAE seeds 6, 5 and 3, and each beside its BC
CAUTIOUS_BETA_3 = (SEED_6["cautious"], *BETA_NLL_CAUTION_RUNS)
CAUTIOUS_BETA_3_WITH_BC = beside(CAUTIOUS_BETA_3, SEED_6["paper"], "a286f485", "dd3a12f2")


def pooled_lines(first: str, second: str) -> tuple[str, str]:
    """The two pooled lines paired_studies prints, "(2,3) pooled: ..." and "(2.5,3.5) ...",
    from the text after each level's label."""
    return f"(2,3) pooled: {first}", f"(2.5,3.5) pooled: {second}"


@pytest.mark.parametrize(
    "model_a, model_b, runs, lines",
    [
        pytest.param(
            "BCE-UI5",
            "BC",
            HARDER_TRACK_RUNS[:3],
            (
                "(2,3) pooled: 25.49 - 27.87 = -2.38 [-5.57, -0.33], p 0.0002 (180 cells), "
                "p 0.0039 by training (9 of 9 below zero)",
                "(2.5,3.5) pooled: 20.62 - 23.29 = -2.68 [-5.60, -0.37], p 0.0002 (180 cells), "
                "p 0.0039 by training (9 of 9 below zero)",
            ),
            id="harder-tracks-three",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            HARDER_TRACK_RUNS,
            (
                "(2,3) pooled: 26.02 - 28.03 = -2.00 [-4.63, -0.28], p 0.0002 (240 cells), "
                "p 0.0007 by training (12 of 12 below zero)",
                "(2.5,3.5) pooled: 21.06 - 23.27 = -2.21 [-4.83, -0.06], p 0.0002 (240 cells), "
                "p 0.0007 by training (12 of 12 below zero)",
            ),
            id="harder-tracks-four",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            (*HARDER_TRACK_RUNS, "92ef20bd"),
            (
                "(2,3) pooled: 26.25 - 27.87 = -1.62 [-4.04, -0.16], p 0.0002 (300 cells), "
                "p 0.0005 by training (14 of 15 below zero)",
                "(2.5,3.5) pooled: 20.82 - 22.78 = -1.96 [-4.29, -0.03], p 0.0002 (300 cells), "
                "p 0.0005 by training (14 of 15 below zero)",
            ),
            id="harder-tracks-five",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            (*HARDER_TRACK_RUNS, "92ef20bd", "a286f485"),
            (
                "(2,3) pooled: 26.34 - 27.88 = -1.54 [-3.70, -0.09], p 0.0002 (360 cells), "
                "p 0.0002 by training (17 of 18 below zero)",
                "(2.5,3.5) pooled: 20.72 - 23.13 = -2.41 [-4.96, -0.36], p 0.0002 (360 cells), "
                "p 0.0005 by training (17 of 18 below zero)",
            ),
            id="harder-tracks-six",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5",
            ("5fcf6940+0072ada1", "92ef20bd"),
            (
                "(2,3) pooled: 29.69 - 27.38 = +2.31 [-0.73, +6.43], p 0.0040 (120 cells), "
                "p 0.0312 by training (0 of 6 below zero)",
                "(2.5,3.5) pooled: 21.78 - 21.12 = +0.66 [-2.91, +4.50], p 0.4469 (120 cells), "
                "p 0.2500 by training (2 of 6 below zero)",
            ),
            id="cautious-ensemble",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5-slow",
            ("5fcf6940+0072ada1", "92ef20bd"),
            (
                "(2,3) pooled: 29.69 - 27.46 = +2.23 [-0.71, +6.24], p 0.0045 (120 cells), "
                "p 0.0312 by training (0 of 6 below zero)",
                "(2.5,3.5) pooled: 21.78 - 22.68 = -0.89 [-4.05, +2.36], p 0.2442 (120 cells), "
                "p 0.2188 by training (4 of 6 below zero)",
            ),
            id="cautious-control",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5",
            ("e0ddd942", "ece8e51e"),
            (
                "(2,3) pooled: 28.77 - 26.80 = +1.98 [-1.05, +6.22], p 0.0150 (120 cells), "
                "p 0.0938 by training (1 of 6 below zero)",
                "(2.5,3.5) pooled: 19.04 - 13.93 = +5.12 [+1.28, +9.30], p 0.0002 (120 cells), "
                "p 0.0312 by training (0 of 6 below zero)",
            ),
            id="cautious-new-tracks-ensemble",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5-slow",
            ("e0ddd942", "ece8e51e"),
            (
                "(2,3) pooled: 28.77 - 27.44 = +1.33 [-1.26, +4.78], p 0.0690 (120 cells), "
                "p 0.4062 by training (2 of 6 below zero)",
                "(2.5,3.5) pooled: 19.04 - 14.29 = +4.75 [+0.88, +8.85], p 0.0002 (120 cells), "
                "p 0.0312 by training (0 of 6 below zero)",
            ),
            id="cautious-new-tracks-control",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5",
            ("e0ddd942", "ece8e51e", "0e90c006"),
            (
                "(2,3) pooled: 28.63 - 26.48 = +2.15 [-0.76, +5.66], p 0.0027 (180 cells), "
                "p 0.0117 by training (1 of 9 below zero)",
                "(2.5,3.5) pooled: 18.73 - 13.54 = +5.19 [+1.59, +9.38], p 0.0002 (180 cells), "
                "p 0.0039 by training (0 of 9 below zero)",
            ),
            id="cautious-three-trainings-ensemble",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5-slow",
            ("e0ddd942", "ece8e51e", "0e90c006"),
            (
                "(2,3) pooled: 28.63 - 26.42 = +2.21 [-0.50, +5.72], p 0.0017 (180 cells), "
                "p 0.0547 by training (2 of 9 below zero)",
                "(2.5,3.5) pooled: 18.73 - 13.34 = +5.39 [+1.86, +9.43], p 0.0002 (180 cells), "
                "p 0.0039 by training (0 of 9 below zero)",
            ),
            id="cautious-three-trainings-control",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BC",
            ("5fcf6940", "92ef20bd", "a286f485"),
            (
                "(2,3) pooled: 29.50 - 27.88 = +1.62 [-0.57, +4.42], p 0.0057 (180 cells), "
                "p 0.0312 by training (1 of 9 below zero)",
                "(2.5,3.5) pooled: 21.73 - 22.96 = -1.23 [-4.48, +1.73], p 0.0420 (180 cells), "
                "p 0.1523 by training (5 of 9 below zero)",
            ),
            id="cautious-seed-4000-three-trainings-bc",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BC",
            beside(BETA_NLL_CAUTION_RUNS, "a286f485", "dd3a12f2"),
            pooled_lines(
                "29.38 - 28.20 = +1.18 [-0.48, +3.84], p 0.0227 (120 cells), "
                "p 0.0312 by training (0 of 6 below zero)",
                "23.67 - 24.03 = -0.37 [-2.78, +1.45], p 0.4951 (120 cells), "
                "p 0.5312 by training (3 of 6 below zero)",
            ),
            id="cautious-bc",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5",
            beside(BETA_NLL_CAUTION_RUNS, "ce329ffb", "1a1e07ff"),
            pooled_lines(
                "29.38 - 27.45 = +1.93 [-0.93, +5.80], p 0.0180 (120 cells), "
                "p 0.0312 by training (0 of 6 below zero)",
                "23.67 - 23.61 = +0.06 [-1.91, +2.25], p 0.9478 (120 cells), "
                "p 0.9375 by training (3 of 6 below zero)",
            ),
            id="cautious-ensemble",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5-slow",
            list(BETA_NLL_CAUTION_RUNS),
            (
                "(2,3) 67da852a: 30.43 - 28.30 = +2.13 [-0.53, +6.00], p 0.0422 (60 cells)",
                *pooled_lines(
                    "29.38 - 28.45 = +0.93 [-1.90, +4.48], p 0.1760 (120 cells), "
                    "p 0.2500 by training (2 of 6 below zero)",
                    "23.67 - 24.61 = -0.94 [-3.58, +1.45], p 0.1345 (120 cells), "
                    "p 0.0625 by training (5 of 6 below zero)",
                ),
            ),
            id="cautious-control",
        ),
        pytest.param(
            "BCE-UI5-slow",
            "BC",
            beside(BETA_NLL_CAUTION_RUNS, "a286f485", "dd3a12f2"),
            pooled_lines(
                "28.45 - 28.20 = +0.25 [-1.65, +2.10], p 0.6591 (120 cells), "
                "p 0.6250 by training (2 of 6 below zero)",
                "24.61 - 24.03 = +0.57 [-2.80, +4.35], p 0.3759 (120 cells), "
                "p 0.5312 by training (3 of 6 below zero)",
            ),
            id="control-bc",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5-cautious",
            beside(BETA_NLL_CAUTION_RUNS, "a286f485", "5fcf6940"),
            pooled_lines(
                "29.38 - 29.88 = -0.49 [-2.83, +1.40], p 0.4041 (120 cells), "
                "p 0.6875 by training (2 of 6 below zero)",
                "23.67 - 22.51 = +1.16 [-1.04, +4.08], p 0.0907 (120 cells), "
                "p 0.0938 by training (1 of 6 below zero)",
            ),
            id="cautious-loss",
        ),
        pytest.param(
            "BCE-UI5",
            "BCE-UI5",
            BETA_NLL_PAIRS,
            pooled_lines(
                "27.45 - 27.19 = +0.26 [-1.46, +1.92], p 0.6426 (120 cells), "
                "p 0.5938 by training (2 of 6 below zero)",
                "23.61 - 21.29 = +2.32 [-0.50, +5.60], p 0.0045 (120 cells), "
                "p 0.0312 by training (0 of 6 below zero)",
            ),
            id="beta-nll-1-paper-loss",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            BETA_NLL_PAIRS,
            pooled_lines(
                "27.45 - 28.20 = -0.75 [-3.66, +1.20], p 0.2269 (120 cells), "
                "p 0.1250 by training (5 of 6 below zero)",
                "23.61 - 24.03 = -0.43 [-3.80, +1.83], p 0.4511 (120 cells), "
                "p 0.6250 by training (3 of 6 below zero)",
            ),
            id="beta-nll-1-bc",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            ["dd3a12f2", "a286f485"],
            pooled_lines(
                "27.19 - 28.20 = -1.01 [-3.77, +0.86], p 0.0787 (120 cells), "
                "p 0.0312 by training (6 of 6 below zero)",
                "21.29 - 24.03 = -2.74 [-7.18, +0.65], p 0.0005 (120 cells), "
                "p 0.0312 by training (6 of 6 below zero)",
            ),
            id="paper-loss-bc",
        ),
        pytest.param(
            "BCE-UI5",
            "BCE-UI5",
            [f"{SEED_6['beta']},{SEED_6['paper']}", *BETA_NLL_PAIRS],
            pooled_lines(
                "26.99 - 25.63 = +1.36 [-0.76, +4.36], p 0.0090 (180 cells), "
                "p 0.0742 by training (2 of 9 below zero)",
                "22.96 - 20.62 = +2.34 [-0.36, +5.52], p 0.0012 (180 cells), "
                "p 0.0039 by training (0 of 9 below zero)",
            ),
            id="three-trainings-beta-nll-1-paper-loss",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            [f"{SEED_6['beta']},{SEED_6['paper']}", *BETA_NLL_PAIRS],
            pooled_lines(
                "26.99 - 28.83 = -1.84 [-4.97, +0.63], p 0.0007 (180 cells), "
                "p 0.0156 by training (8 of 9 below zero)",
                "22.96 - 23.87 = -0.91 [-3.72, +1.13], p 0.0540 (180 cells), "
                "p 0.1406 by training (6 of 9 below zero)",
            ),
            id="three-trainings-beta-nll-1-bc",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            [SEED_6["paper"], "dd3a12f2", "a286f485"],
            pooled_lines(
                "25.63 - 28.83 = -3.20 [-8.29, +0.34], p 0.0002 (180 cells), "
                "p 0.0039 by training (9 of 9 below zero)",
                "20.62 - 23.87 = -3.25 [-6.91, -0.31], p 0.0002 (180 cells), "
                "p 0.0039 by training (9 of 9 below zero)",
            ),
            id="three-trainings-paper-loss-bc",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BC",
            CAUTIOUS_BETA_3_WITH_BC,
            pooled_lines(
                "28.99 - 28.83 = +0.16 [-2.46, +2.78], p 0.7563 (180 cells), "
                "p 0.8242 by training (2 of 9 below zero)",
                "23.33 - 23.87 = -0.53 [-2.28, +1.05], p 0.2342 (180 cells), "
                "p 0.2656 by training (5 of 9 below zero)",
            ),
            id="three-trainings-cautious-bc",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5",
            beside(CAUTIOUS_BETA_3, SEED_6["beta"], "ce329ffb", "1a1e07ff"),
            pooled_lines(
                "28.99 - 26.99 = +2.00 [-0.39, +5.13], p 0.0027 (180 cells), "
                "p 0.0039 by training (0 of 9 below zero)",
                "23.33 - 22.96 = +0.37 [-1.54, +2.66], p 0.4896 (180 cells), "
                "p 0.3438 by training (4 of 9 below zero)",
            ),
            id="three-trainings-cautious-ensemble",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5-slow",
            list(CAUTIOUS_BETA_3),
            (
                "(2,3) f55b14a0: 28.20 - 26.37 = +1.83 [-0.93, +5.45]",
                "(2.5,3.5) f55b14a0: 22.67 - 21.38 = +1.28 [-2.47, +5.40]",
                *pooled_lines(
                    "28.99 - 27.76 = +1.23 [-0.89, +3.98], p 0.0237 (180 cells), "
                    "p 0.0820 by training (3 of 9 below zero)",
                    "23.33 - 23.53 = -0.20 [-2.98, +2.72], p 0.7313 (180 cells), "
                    "p 0.7148 by training (5 of 9 below zero)",
                ),
            ),
            id="three-trainings-cautious-control",
        ),
        pytest.param(
            "BCE-UI5-slow",
            "BC",
            CAUTIOUS_BETA_3_WITH_BC,
            pooled_lines(
                "27.76 - 28.83 = -1.07 [-4.20, +1.33], p 0.0485 (180 cells), "
                "p 0.2188 by training (5 of 9 below zero)",
                "23.53 - 23.87 = -0.33 [-4.06, +3.23], p 0.5671 (180 cells), "
                "p 0.6797 by training (5 of 9 below zero)",
            ),
            id="three-trainings-control-bc",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            beside(VARIANCE_HEAD, *BC_BY_CM_VAE),
            pooled_lines(
                "27.46 - 28.83 = -1.37 [-3.69, +0.49], p 0.0190 (180 cells), "
                "p 0.0508 by training (7 of 9 below zero)",
                "23.77 - 23.87 = -0.09 [-2.44, +2.19], p 0.8415 (180 cells), "
                "p 0.8750 by training (2 of 9 below zero)",
            ),
            id="variance-head-bc",
        ),
        pytest.param(
            "BCE-UI5",
            "BCE-UI5",
            beside(VARIANCE_HEAD, *JOINT_FIT_BY_CM_VAE),
            (
                "(2,3) 5e854388,ef02df46: 28.07 - 26.07 = +2.00 [-0.80, +4.95], p 0.0937 "
                "(60 cells)",
                "(2.5,3.5) 5e854388,ef02df46: 24.12 - 21.67 = +2.45 [+0.07, +5.75], p 0.0100 "
                "(60 cells)",
                *pooled_lines(
                    "27.46 - 26.99 = +0.47 [-1.67, +2.74], p 0.4014 (180 cells), "
                    "p 0.4844 by training (4 of 9 below zero)",
                    "23.77 - 22.96 = +0.81 [-1.26, +3.40], p 0.1045 (180 cells), "
                    "p 0.1328 by training (2 of 9 below zero)",
                ),
            ),
            id="variance-head-joint-fit",
        ),
        pytest.param(
            "BCE-UI5",
            "BCE-UI5",
            beside(VARIANCE_HEAD, *BC_BY_CM_VAE),
            pooled_lines(
                "27.46 - 25.63 = +1.83 [-1.25, +6.17], p 0.0030 (180 cells), "
                "p 0.1367 by training (3 of 9 below zero)",
                "23.77 - 20.62 = +3.16 [+0.23, +7.00], p 0.0002 (180 cells), "
                "p 0.0039 by training (0 of 9 below zero)",
            ),
            id="variance-head-paper-loss",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5",
            beside(VARIANCE_HEAD_CAUTIOUS, *VARIANCE_HEAD),
            pooled_lines(
                "28.97 - 27.46 = +1.51 [-1.27, +4.95], p 0.0152 (180 cells), "
                "p 0.0547 by training (3 of 9 below zero)",
                "23.87 - 23.77 = +0.10 [-2.03, +2.31], p 0.8510 (180 cells), "
                "p 0.8672 by training (4 of 9 below zero)",
            ),
            id="variance-head-cautious-ensemble",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BC",
            beside(VARIANCE_HEAD_CAUTIOUS, *BC_BY_CM_VAE),
            pooled_lines(
                "28.97 - 28.83 = +0.14 [-3.33, +3.16], p 0.8130 (180 cells), "
                "p 0.8945 by training (3 of 9 below zero)",
                "23.87 - 23.87 = +0.01 [-1.79, +1.92], p 1.0000 (180 cells), "
                "p 1.0000 by training (5 of 9 below zero)",
            ),
            id="variance-head-cautious-bc",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5-slow",
            [f"{a}+{b}" for a, b in zip(VARIANCE_HEAD_CAUTIOUS, VARIANCE_HEAD_CONTROL)],
            pooled_lines(
                "28.97 - 28.22 = +0.76 [-1.78, +3.78], p 0.1892 (180 cells), "
                "p 0.3281 by training (4 of 9 below zero)",
                "23.87 - 23.45 = +0.42 [-2.00, +2.84], p 0.4861 (180 cells), "
                "p 0.4258 by training (3 of 9 below zero)",
            ),
            id="variance-head-cautious-control",
        ),
        pytest.param(
            "BCE-UI5-slow",
            "BCE-UI5",
            beside(VARIANCE_HEAD_CONTROL, *VARIANCE_HEAD),
            pooled_lines(
                "28.22 - 27.46 = +0.76 [-0.67, +2.50], p 0.0685 (180 cells), "
                "p 0.1719 by training (2 of 9 below zero)",
                "23.45 - 23.77 = -0.32 [-1.94, +0.92], p 0.3389 (180 cells), "
                "p 0.4062 by training (4 of 9 below zero)",
            ),
            id="variance-head-control-ensemble",
        ),
        pytest.param(
            "BCE-UI5-slow",
            "BC",
            beside(VARIANCE_HEAD_CONTROL, *BC_BY_CM_VAE),
            pooled_lines(
                "28.22 - 28.83 = -0.61 [-2.55, +0.81], p 0.2047 (180 cells), "
                "p 0.3008 by training (5 of 9 below zero)",
                "23.45 - 23.87 = -0.42 [-3.26, +2.44], p 0.4664 (180 cells), "
                "p 0.5703 by training (5 of 9 below zero)",
            ),
            id="variance-head-control-bc",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            beside(MENDED_INIT, *BC_BY_CM_VAE),
            pooled_lines(
                "26.39 - 28.83 = -2.44 [-6.40, +0.56], p 0.0002 (180 cells), "
                "p 0.0117 by training (8 of 9 below zero)",
                "22.06 - 23.87 = -1.81 [-3.99, -0.13], p 0.0005 (180 cells), "
                "p 0.0039 by training (9 of 9 below zero)",
            ),
            id="mended-init-bc",
        ),
        pytest.param(
            "BCE-UI5",
            "BCE-UI5",
            beside(MENDED_INIT, *BC_BY_CM_VAE),
            pooled_lines(
                "26.39 - 25.63 = +0.76 [-0.51, +3.06], p 0.0805 (180 cells), "
                "p 0.1016 by training (3 of 9 below zero)",
                "22.06 - 20.62 = +1.44 [-0.49, +3.99], p 0.0030 (180 cells), "
                "p 0.0625 by training (3 of 9 below zero)",
            ),
            id="mended-init-old-init",
        ),
        pytest.param(
            "BCE-UI5",
            "BC",
            beside(MENDED_HEAD, *BC_BY_CM_VAE),
            pooled_lines(
                "28.32 - 28.83 = -0.51 [-2.42, +1.39], p 0.2944 (180 cells), "
                "p 0.4102 by training (8 of 9 below zero)",
                "23.96 - 23.87 = +0.09 [-1.61, +2.09], p 0.8500 (180 cells), "
                "p 0.8750 by training (5 of 9 below zero)",
            ),
            id="mended-head-bc",
        ),
        pytest.param(
            "BCE-UI5",
            "BCE-UI5",
            beside(MENDED_HEAD, *VARIANCE_HEAD),
            pooled_lines(
                "28.32 - 27.46 = +0.86 [-0.63, +3.00], p 0.0850 (180 cells), "
                "p 0.1406 by training (3 of 9 below zero)",
                "23.96 - 23.77 = +0.18 [-1.74, +2.09], p 0.6771 (180 cells), "
                "p 0.7891 by training (5 of 9 below zero)",
            ),
            id="mended-head-old-head",
        ),
        pytest.param(
            "BCE-UI5",
            "BCE-UI5",
            beside(MENDED_HEAD, *MENDED_INIT),
            pooled_lines(
                "28.32 - 26.39 = +1.93 [-0.99, +5.59], p 0.0017 (180 cells), "
                "p 0.0625 by training (3 of 9 below zero)",
                "23.96 - 22.06 = +1.90 [-0.27, +4.87], p 0.0017 (180 cells), "
                "p 0.0078 by training (1 of 9 below zero)",
            ),
            id="mended-head-mended-paper-loss",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5",
            beside((MENDED_HEAD_CAUTION,), MENDED_HEAD[0]),
            pooled_lines(
                "27.68 - 29.15 = -1.47 [-6.18, +2.45], p 0.2044 (60 cells), "
                "p 0.7500 by training (2 of 3 below zero)",
                "22.20 - 23.07 = -0.87 [-4.10, +1.90], p 0.3722 (60 cells), "
                "p 0.7500 by training (2 of 3 below zero)",
            ),
            id="mended-head-cautious-ensemble-by-training",
        ),
        pytest.param(
            "BCE-UI5-cautious",
            "BCE-UI5-slow",
            (MENDED_HEAD_CAUTION,),
            pooled_lines(
                "27.68 - 29.43 = -1.75 [-6.12, +1.53], p 0.0925 (60 cells), "
                "p 0.2500 by training (3 of 3 below zero)",
                "22.20 - 22.32 = -0.12 [-4.50, +4.02], p 0.9385 (60 cells), "
                "p 1.0000 by training (1 of 3 below zero)",
            ),
            id="mended-head-cautious-control-by-training",
        ),
        pytest.param(
            "BC",
            "BC",
            ANNEALED_BC,
            (
                "(2,3) 19f8b4d4,b737dbf8: 29.97 - 27.90 = +2.07 [-0.37, +5.50], p 0.0352",
                "(2,3) 0c1a9aa1,7c1c9a5c: 29.15 - 28.07 = +1.08 [-0.15, +4.47], p 0.2507",
                "(2,3) 8ca9acc3,f948700d: 30.03 - 26.78 = +3.25 [+0.00, +7.85], p 0.0047",
                "(2.5,3.5) 0c1a9aa1,7c1c9a5c: 21.82 - 24.40 = -2.58 [-7.95, +1.77], p 0.0497",
                *pooled_lines(
                    "29.72 - 27.58 = +2.13 [-0.02, +5.42], p 0.0002 (180 cells), "
                    "p 0.0039 by training (0 of 9 below zero)",
                    "23.47 - 23.08 = +0.39 [-3.58, +3.92], p 0.5554 (180 cells), "
                    "p 0.7344 by training (3 of 9 below zero)",
                ),
            ),
            id="annealed-cm-vae-bc",
        ),
    ],
)
def test_the_pools_over_cm_vaes_cited_follow_from_the_kept_flights(
    model_a, model_b, runs, lines, capsys
):
    """The pools of docs/studies.md and the README, over several CM-VAE trainings on the same
    tracks (nested bootstrap, sign flips by cell and by policy training), as they cite them.
    A source is a run, runs joined by + (a study and its control's own run) or `A,B` (model_a
    from A, model_b from B: the study it flew beside on the same tracks and trainings' seeds).
    Harder tracks: BCE-UI5 - BC over three to six trainings. The cautious model (paper's loss)
    against BCE-UI5 and its control over seeds 3 and 4 on each set of tracks, over 3, 4 and 5,
    and against BC on the seed-4000 tracks. beta = 1 over seeds 3 and 5, then 6, 3 and 5:
    BCE-UI5 against the paper's loss and BC (and the paper's loss against BC over the same
    trainings); the cautious model and its control against BC, the beta = 1 BCE-UI5, each other
    and (over two) the cautious model on the paper's loss. BC on the cosine-annealed CM-VAEs
    against BC on their constant-rate pairs, seeds 0, 1 and 2."""
    sources = [kept_pair(pair) for pair in runs]
    analysis_script("paired_studies").pooled(model_a, model_b, sources)
    printed = capsys.readouterr().out
    for line in lines:
        assert line in printed


@pytest.mark.parametrize(
    "run, cautious, control",
    [
        ("5fcf6940+0072ada1", "1.053 over 84", "1.051 over 88"),
        ("92ef20bd", "1.045 over 71", "1.052 over 77"),
        ("e0ddd942", "1.065 over 65", "1.052 over 68"),
        ("ece8e51e", "1.057 over 57", "1.051 over 59"),
        ("b3131dc2", "1.048 over 54", "1.051 over 55"),
        ("0e90c006", "1.049 over 48", "1.052 over 48"),
        ("a286f485", "1.040 over 74", "1.051 over 69"),
        ("ce329ffb+6f6d9d1f", "1.035 over 83", "1.051 over 86"),
        ("1a1e07ff+67da852a", "1.042 over 89", "1.051 over 91"),
        ("ef02df46+f55b14a0", "1.039 over 75", "1.052 over 75"),
        ("5e854388+7daf59c2+21508365", "1.059 over 82", "1.052 over 87"),  # the head fit
        ("44bf178e+b000dbae+a15753e1", "1.048 over 89", "1.051 over 92"),
        ("bb05d481+f711f1b0+9a16edcf", "1.050 over 86", "1.051 over 84"),
        (f"{MENDED_HEAD[0]}+{MENDED_HEAD_CAUTION}", "1.054 over 77", "1.051 over 85"),
        ("5e854388", None, None),  # BCE-UI5 alone
    ],
)
def test_the_lap_ratios_cited_follow_from_the_kept_flights(run, cautious, control, capsys):
    """docs/studies.md's lap-time ratios against BCE-UI5 (how much slower the cautious model
    and its control fly), on the flights both finished; BCE-UI5 against itself is 1."""
    analysis_script("paired_studies").lap_ratios("BCE-UI5", kept_flights(run))
    printed = capsys.readouterr().out.splitlines()
    if cautious is None:
        assert not any(line.startswith("BCE-UI5-cautious") for line in printed)
    else:
        assert f"BCE-UI5-cautious: {cautious} flights" in printed
    if control is None:
        assert not any(line.startswith("BCE-UI5-slow") for line in printed)
    else:
        assert f"BCE-UI5-slow: {control} flights" in printed
    assert any(line.startswith("BCE-UI5: 1.000 over") for line in printed)
    with pytest.raises(SystemExit, match="'BC-nope' finished no flight"):
        analysis_script("paired_studies").lap_ratios("BC-nope", kept_flights(run))


def test_a_control_flown_in_its_own_run_joins_the_study_it_pairs_with(capsys):
    """`A+B` reads two runs as one: within the joined run, the cautious model against its
    control is the cross-run figure above; a model flown in both runs is refused."""
    script = analysis_script("paired_studies")
    script.pooled("BCE-UI5-cautious", "BCE-UI5-slow", [kept_flights("5fcf6940+0072ada1")])
    assert (
        "(2,3) 5fcf6940+0072ada1: 30.63 - 27.80 = +2.83 [-0.67, +7.20], p 0.0230 (60 cells)"
        in capsys.readouterr().out
    )
    with pytest.raises(SystemExit, match=r"\['BC', 'BCE-UI5', 'expert'\] flown in more than one"):
        script.read_rows(kept_flights("5fcf6940+fa5c217e"))


@pytest.mark.parametrize("flights", RUNS, ids=[p.parent.name for p in RUNS])
def test_kept_tables_follow_from_the_kept_flights(flights):
    script = analysis_script("paired_studies")
    table = list(csv.DictReader((flights.parent / "table1.csv").open()))
    for row in table:
        by_level = script.flights(str(flights), row["model"])
        assert {f"gates_mean {level}" for level in by_level} <= set(row)
        for level, rows in by_level.items():
            cells, _ = script.cells_and_flights(rows)
            interval = stats.bootstrap_interval(cells)
            kept = [float(row[f"gates_{k} {level}"]) for k in ("mean", "ci_low", "ci_high")]
            assert kept == pytest.approx([interval.mean, interval.low, interval.high], abs=1e-4)
    comparisons = flights.parent / "comparisons.csv"
    for row in csv.DictReader(comparisons.open()) if comparisons.is_file() else []:
        a, b = row["comparison"].split(" - ")
        cells_a, cells_b = script.paired_cells(
            script.flights(str(flights), a), script.flights(str(flights), b), row["level"]
        )
        d = stats.paired_difference(cells_a, cells_b)
        kept = [float(row[k]) for k in ("mean", "ci_low", "ci_high", "p_value")]
        assert kept == pytest.approx([d.mean, d.low, d.high, d.p_value], abs=1e-3)


@pytest.fixture(scope="module")
def failures_beyond_training():
    """docs/analysis/failures_beyond_training.py on the four kept harder-track runs."""
    script = analysis_script("failures_beyond_training")
    runs = [RUNS[0].parents[1] / r for r in HARDER_TRACK_RUNS]
    return script, runs, script.main("BCE-UI5", "BC", runs)


def test_the_failure_classes_account_for_every_kept_flight(failures_beyond_training):
    """Gates reached and failed, summed over the classes, are those of flights.csv."""
    script, runs, result = failures_beyond_training
    reached, failed = defaultdict(int), defaultdict(int)
    track = OmegaConf.load(runs[0] / "config.yaml").track
    total = track.num_gates * track.laps
    for run in runs:
        for row in csv.DictReader((run / "flights.csv").open()):
            level = level_name((float(row["radius_noise"]), float(row["height_noise"])))
            lost = row["ending"] in script.FAILED
            reached[(row["model"], level)] += min(int(row["gates_passed"]) + lost, total)
            failed[(row["model"], level)] += lost
    assert failed[("BC", "(2,3)")] > 0 and failed[("expert", "(2,3)")] == 0
    assert {k: sum(c[0] for c in v.values()) for k, v in result["counts"].items()} == reached
    assert {k: sum(c[1] for c in v.values()) for k, v in result["counts"].items()} == failed


def test_training_tracks_never_step_beyond_their_bounds_and_harder_ones_do(
    failures_beyond_training,
):
    """The class boundary is the training tracks' own: no gate of 200 tracks drawn at
    collect.policy's noise lies beyond it, while the harder levels' tracks often do."""
    script, runs, _ = failures_beyond_training
    config = OmegaConf.to_container(OmegaConf.load(runs[0] / "config.yaml"), resolve=True)
    bounds = script.training_bounds(config)
    policy = config["collect"]["policy"]

    def beyond(radius_noise: float, height_noise: float) -> int:
        tracks = [build_track(config, radius_noise, height_noise, seed) for seed in range(200)]
        gates = range(config["track"]["num_gates"])
        return sum(script.beyond_training(t, k, bounds) for t in tracks for k in gates)

    assert bounds == (policy["height_noise"], 2 * policy["radius_noise"])
    assert beyond(policy["radius_noise"], policy["height_noise"]) == 0
    assert beyond(2.0, 3.0) > 200


def test_the_failures_beyond_training_cited_follow_from_the_kept_flights(failures_beyond_training):
    """docs/studies.md's figures: no learned failure at a gate within the training tracks'
    steps at (2,3), the height failures that undershot, and BCE-UI5 - BC in the share of
    flights failing beyond the steps."""
    _, _, result = failures_beyond_training
    assert all(result["counts"][(m, "(2,3)")]["within"][1] == 0 for m in ("BC", "BCE-UI5"))
    height = [c["height"] for c in result["counts"].values()]
    assert (sum(c[2] for c in height), sum(c[1] for c in height)) == (326, 327)  # undershot
    cited = {"(2,3)": (0.054, -0.008, 0.158, 0.0012), "(2.5,3.5)": (0.067, -0.013, 0.167, 0.0020)}
    for level, figures in cited.items():
        d, _, _ = result["pooled"][(level, "beyond")]
        assert [d.mean, d.low, d.high, d.p_value] == pytest.approx(figures, abs=6e-4)


@pytest.mark.parametrize(
    "side, cited",
    [
        (0, {"(2,3)": (0, 16, 3), "(2.5,3.5)": (0, 31, 28)}),  # cosine-annealed CM-VAEs
        (1, {"(2,3)": (1, 24, 7), "(2.5,3.5)": (0, 39, 26)}),  # their constant-rate pairs
    ],
    ids=["cosine", "constant"],
)
def test_the_annealed_cm_vaes_failure_classes_cited_follow_from_the_kept_flights(side, cited):
    """docs/studies.md's counts of BC's failed flights on the three CM-VAE pairs of "The
    annealed CM-VAE flown", within the training tracks' steps, beyond them in height, in radius
    only: every one but one beyond the steps, and every height failure an undershoot."""
    script = analysis_script("failures_beyond_training")
    runs = [RUNS[0].parents[1] / pair.split(",")[side] for pair in ANNEALED_BC]
    counts = script.main("BC", "BC", runs)["counts"]
    for level, failed in cited.items():
        assert tuple(counts[("BC", level)][c][1] for c in script.CLASSES) == failed
        height = counts[("BC", level)]["height"]
        assert height[2] == height[1]
