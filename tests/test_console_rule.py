"""The console rule itself (tests/console.py), on known lines: what counts as a library's."""

from tests.console import MAX_LINE, check_console, is_library_line


def test_library_lines_are_told_from_dasp_lines():
    library = [
        "2026/12/24 18:45:11 INFO mlflow.store.db.utils: Creating initial MLflow database tables...",
        "2026-12-24 18:45:34,948\tINFO worker.py:2016 -- Started a local Ray instance.",
        "[2026-12-24 18:45:28,634 I 3606 3606] authentication_token_loader.cc:421: Generated new token",
        "W1222 15:27:50.095000 17266 torch/_export/non_strict_utils.py:825] dimension inputs[0]",
        "(TrainController pid=4122) Requesting resources: {'CPU': 1.0} * 2",
        "(RayTrainWorker pid=4226) Setting up process group for: env:// [rank=0, world_size=2]",
        "/x/y.py:3: UserWarning: `concurrency` is deprecated",
        "Downloading artifacts: 100%|██████████| 1/1 [00:00<00:00, 58.06it/s]",
        "Traceback (most recent call last):",
        "(raylet) [2026-12-22 15:28:04,984 E 17582 17594] file_system_monitor.cc:116: /tmp/ray is over 95% full",
        "(raylet, ip=10.0.0.2) A worker died or was killed while executing a task",
        "(autoscaler +3s) Tip: use `ray status` to view detailed cluster status.",
    ]
    own = [
        "(RayTrainWorker pid=4226) [dasp] step 1/4 | self=0.3286 | lr 3.00e-05 | ETA 19s",
        "[day] teacher-day done in 12 s: best validation abs_rel@60 0.8371 (1.00x a constant) at step 4",
        "=== 4/6 DASP (dasp) on 2 Ray workers ===",
        "| DASP | 60 m | 0.658 | 5.794 | 11.400 | 0.819 | 0.149 | 0.297 | 0.467 |",
        "total: 123s (2.0 min)",
    ]
    assert [is_library_line(line) for line in library] == [True] * len(library)
    assert [is_library_line(line) for line in own] == [False] * len(own)


def test_the_rule_counts_shares_long_lines_colour_and_carriage_returns():
    good = "\n".join(["[dasp] a line"] * 8 + ["2026/12/24 18:45:11 INFO mlflow: x"] * 2) + "\n\n"
    assert check_console(good).problems() == [] and check_console(good).own_share == 0.8
    noisy = good + "2026/12/24 18:45:11 INFO mlflow: y\n"
    assert "8 of 11 lines are dasp's" in check_console(noisy).problems()[0]
    assert len(check_console("[dasp] " + "x" * MAX_LINE).long) == 1
    coloured = check_console("\x1b[36m(TrainController pid=1)\x1b[0m Started training worker group")
    assert coloured.ansi == 1 and coloured.own == 0  # the colour does not hide Ray's prefix
    bar = check_console("synthetic:   0%|  | 0/60\rsynthetic: 100%|##| 60/60\n")
    assert bar.carriage_returns == 1 and bar.own == 0
