"""figure_tables.budget_markdown on crafted summaries: the learners' rows, the verdict
words from the interval, seed and x filtering, untrained references left out."""

from uavris_agent.figure_tables import budget_markdown


def _vs(series, mean, ci, seed=0, x=None):
    return {"series": series, "x": x, "seed": seed,
            "return": {"mean": mean, "ci95": ci, "excludes_zero": abs(mean) > ci}}


def _fl(series, rounds, mean, ci, seed=0):
    return {"series": series, "x": None, "seed": seed, "rounds": rounds,
            "last_minus_previous": {"mean": mean, "ci95": ci}, "flat": abs(mean) <= ci}


def test_rows_and_words():
    short = {"budget": "full",
             "vs_best_constant": [_vs("A: c | D-DQN", -20.0, 5.0), _vs("A: c | static", 1.0, 2.0),
                                  _vs("A: c | D-DQN", 99.0, 1.0, seed=10000)],
             "training_flatness": [_fl("A: c | D-DQN", 200, 5.0, 1.0)]}
    long = {"budget": "paper",
            "vs_best_constant": [_vs("A: c | D-DQN", 8.0, 3.0), _vs("A: c | static", 1.0, 2.0),
                                 _vs("A: c | D-DQN", 50.0, 1.0, x=3.0)],
            "training_flatness": [_fl("A: c | D-DQN", 2000, 0.5, 1.0)]}
    lines = budget_markdown(short, long).splitlines()
    assert lines[0].startswith("| configuration | learner | full: rounds")
    assert lines[2:] == ["| A: c | D-DQN | 200: -20.0 ± 5.0 (trails it) | "
                         "2000: +8.0 ± 3.0 (beats it) | +0.5 ± 1.0 (flat) |"]
