"""The policy zoo (torchrl_htse.zoo): a population exported to one file and loaded back as acting agents, a zoo
rebuilt from a run directory, ``python -m torchrl_htse.zoo export``, and files that are not zoos."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys

import pytest
import torch
from helpers import corrupted_copy, eval_returns
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_htse.envs import PointEnv
from torchrl_htse.experiment import PopulationConfig, evaluate_population, make_population
from torchrl_htse.tasks import INTERSECTION, MAZE, POINT
from torchrl_htse.zoo import (
    UncheckedZooWarning,
    export_population,
    export_run,
    load_population,
    main,
    rebuild_population,
)


def recorded(zoo) -> list[float]:
    return [agent.return_ for agent in zoo.agents]


def test_an_exported_population_loads_back_with_what_its_evaluation_measured(tmp_path):
    torch.manual_seed(0)
    population = make_population(PopulationConfig(num_agents=3, envs_per_agent=1, steps_per_iteration=8))
    evaluation = evaluate_population(population.collector, POINT, seed=1)
    z, embedding = torch.randn(3, 4), torch.randn(3, 5)
    path = export_population(
        population, tmp_path / "zoo.pt", task=POINT, evaluation=evaluation, eval_seed=1, z=z,
        embedding=embedding, iteration=7, note="tiny",
    )  # fmt: skip
    assert [p.name for p in tmp_path.iterdir()] == ["zoo.pt"], "written atomically: no temporary file left"

    zoo = load_population(path)
    assert (zoo.task_name, zoo.task, zoo.eval_seed, zoo.iteration) == ("point", POINT, 1, 7)
    assert zoo.metadata == {"note": "tiny"} and zoo.task_options == {}
    assert [agent.index for agent in zoo.agents] == [0, 1, 2]
    assert recorded(zoo) == evaluation.returns.tolist()
    for i, agent in enumerate(zoo.agents):
        assert agent.success == bool(evaluation.reached_goal[i]) and agent.route == evaluation.route_name_of(
            i
        )
        assert agent.z == pytest.approx(z[i].tolist()) and agent.embedding == pytest.approx(
            embedding[i].tolist()
        )
        assert agent.length == int(evaluation.lengths[i])
        assert torch.equal(agent.trajectory, evaluation.positions[i])

    # each loaded agent acts as its slot of the population did, on inputs without an agent dimension
    observation = PointEnv(5, seed=0).reset()["observation"]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        expected = population.ppo.actor(
            TensorDict(observation=observation.expand(3, 5, 6).clone(), batch_size=[3, 5])
        )["action"]
        for i, agent in enumerate(zoo.agents):
            action = agent.actor(TensorDict(observation=observation.clone(), batch_size=[5]))["action"]
            assert action.shape == (5, 2)
            torch.testing.assert_close(action, expected[i])
        together = zoo.population_actor()(
            TensorDict(observation=observation.expand(3, 5, 6).clone(), batch_size=[3, 5])
        )
    torch.testing.assert_close(together["action"], expected)
    population.collector.shutdown()
    # replayed deterministically on the recorded seed, every agent gets its recorded return
    assert zoo.evaluate().returns.tolist() == recorded(zoo)


def test_without_an_evaluation_the_export_makes_one_on_the_seed_it_records(tmp_path):
    population = make_population(PopulationConfig(num_agents=2, envs_per_agent=1, steps_per_iteration=8))
    path = export_population(population, tmp_path / "zoo.pt", task=POINT, eval_seed=3)
    expected = evaluate_population(population.collector, POINT, seed=3).returns.tolist()
    population.collector.shutdown()
    zoo = load_population(path)
    assert recorded(zoo) == expected and zoo.eval_seed == 3 and zoo.iteration is None
    assert all(agent.z is None and agent.embedding is None for agent in zoo.agents)


def test_a_runs_zoo_is_rebuilt_from_its_last_checkpoint(dvd_run, tmp_path):
    """The zoo the recipe wrote and the one rebuilt from the checkpoint record the run's final evaluation."""
    final = json.loads((dvd_run / "summary.json").read_text())["final_returns"]
    written = load_population(dvd_run / "zoo.pt")
    assert recorded(written) == pytest.approx(final) and written.iteration == 2

    rebuilt = rebuild_population(dvd_run)
    assert rebuilt.iteration == 2 and rebuilt.z is None and rebuilt.embed is None, "DvD-PPO has no codes"
    assert rebuilt.cfg.num_agents == 3 and rebuilt.task is POINT
    rebuilt.population.collector.shutdown()

    (dvd_run / "zoo.pt").unlink()
    assert export_run(dvd_run) == dvd_run / "zoo.pt", "the default place"
    again = load_population(export_run(dvd_run, tmp_path / "elsewhere" / "rebuilt.pt"))
    assert recorded(again) == recorded(written) == recorded(load_population(dvd_run / "zoo.pt"))
    assert again.metadata["run"] == str(dvd_run)
    # the zoo needs nothing of the run: replayed without it, the agents give the recorded returns
    shutil.rmtree(dvd_run)
    assert again.evaluate().returns.tolist() == recorded(again)


def test_the_zoo_of_an_earlier_evaluation_records_that_evaluations_returns(dvd_run, capsys):
    main(["export", str(dvd_run), "--iteration", "1"])
    zoo = load_population(dvd_run / "zoo-1.pt")
    assert zoo.iteration == 1 and recorded(zoo) == pytest.approx(eval_returns(dvd_run, 1), rel=1e-5)
    assert recorded(zoo) != pytest.approx(eval_returns(dvd_run, 2)), "another population than the last one"
    best = max(zoo.agents, key=lambda agent: agent.return_)
    assert capsys.readouterr().out.startswith(
        f"{dvd_run / 'zoo-1.pt'}: 3 agents of point at iteration 1; best agent {best.index}"
    )
    with pytest.raises(SystemExit, match=r"iteration must be one of the evaluations .* \[1, 2\]; got 5"):
        main(["export", str(dvd_run), "--iteration", "5"])


def test_python_m_zoo_export_writes_the_zoo_and_loads_it_in_a_fresh_process(tiny_dvd_run, tmp_path):
    out = tmp_path / "zoo.pt"
    result = subprocess.run(
        [sys.executable, "-m", "torchrl_htse.zoo", "export", str(tiny_dvd_run), "--out", str(out)],
        capture_output=True, text=True, timeout=300, check=False, cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    zoo = load_population(out)
    best = max(zoo.agents, key=lambda agent: agent.return_)
    assert recorded(zoo) == recorded(load_population(tiny_dvd_run / "zoo.pt"))
    assert result.stdout.strip() == (
        f"{out}: 3 agents of point at iteration 2; best agent {best.index}, return {best.return_:.1f}"
    )


def test_a_zoo_that_is_not_one_is_refused_naming_the_file(tmp_path):
    bad = tmp_path / "zoo.pt"
    bad.write_bytes(b"not a zoo")
    with pytest.raises(ValueError, match=r"zoo\.pt cannot be read as a zoo"):
        load_population(bad)
    torch.save({"version": 99}, bad)
    with pytest.raises(ValueError, match="not a zoo of version 3"):
        load_population(bad)
    with pytest.raises(ValueError, match=r"nowhere\.pt cannot be read as a zoo"):
        load_population(tmp_path / "nowhere.pt")


def test_a_run_without_a_population_is_refused_naming_the_file(dvd_run):
    config = json.loads((dvd_run / "config.json").read_text())
    (dvd_run / "config.json").write_text(json.dumps({k: v for k, v in config.items() if k != "dvd_lambda"}))
    with pytest.raises(ValueError, match=r"config\.json is not the config of an HTSE, DvD-PPO or QD-PPO run"):
        export_run(dvd_run)
    for name in ("last.pt", "last.pt.sha256"):
        (dvd_run / "checkpoints" / name).unlink()
    with pytest.raises(
        SystemExit, match=r"error: .*last\.pt does not exist: the run has no population to export"
    ):
        main(["export", str(dvd_run)])
    with pytest.raises(ValueError, match=r"config\.json"):
        export_run(dvd_run.parent / "no_run")


def test_a_corrupted_zoo_is_refused_naming_the_file(tiny_dvd_run, tmp_path):
    bad = corrupted_copy(tiny_dvd_run / "zoo.pt", tmp_path / "copied.pt")
    with pytest.raises(ValueError, match=r"copied\.pt does not match the SHA-256 it carries .* corrupted"):
        load_population(bad)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes((tiny_dvd_run / "zoo.pt").read_bytes()[:-100])
    with pytest.raises(ValueError, match=r"truncated\.pt cannot be read as a zoo"):
        load_population(truncated)


def test_a_zoo_of_version_2_without_a_digest_loads_with_a_warning(tiny_dvd_run, tmp_path):
    outer = torch.load(tiny_dvd_run / "zoo.pt", weights_only=True)
    assert outer["sha256"] and outer["version"] == 3
    payload = torch.load(io.BytesIO(outer["payload"].numpy().tobytes()), weights_only=False)
    old = tmp_path / "old.pt"
    torch.save({**payload, "version": 2}, old)  # the layout zoos had before they carried a SHA-256
    with pytest.warns(UncheckedZooWarning, match=r"old\.pt is a zoo of version 2, .* loaded unchecked"):
        zoo = load_population(old)
    assert recorded(zoo) == recorded(load_population(tiny_dvd_run / "zoo.pt"))


def test_a_zoo_is_evaluated_only_on_a_task_whose_shapes_it_was_trained_on(tiny_dvd_run):
    zoo = load_population(tiny_dvd_run / "zoo.pt")
    assert zoo.evaluate(task=MAZE).returns.shape == (3,), "another task with POINT's observations and actions"
    with pytest.raises(ValueError, match=r"^task: .* trained on 'point', and task 'intersection' gives "):
        zoo.evaluate(task=INTERSECTION)
    with pytest.raises(ValueError, match=r"task must be a torchrl_htse\.tasks\.Task, got str"):
        zoo.evaluate(task="maze")


def test_zoo_export_refuses_a_zoo_file_for_a_run_and_a_folder_or_unwritable_place_for_out(
    tiny_dvd_run, tmp_path
):
    with pytest.raises(SystemExit, match=r"^error: run_dir must be a run directory; .*zoo\.pt is a file"):
        main(["export", str(tiny_dvd_run / "zoo.pt")])
    with pytest.raises(
        SystemExit, match=r"^error: out must be the zoo file to write, e\.g\. .*; .* is a folder"
    ):
        main(["export", str(tiny_dvd_run), "--out", str(tmp_path)])
    population = make_population(PopulationConfig(num_agents=2, envs_per_agent=1, steps_per_iteration=8))
    blocked = tmp_path / "a_file"
    blocked.write_text("")
    with pytest.raises(ValueError, match=r"a_file/zoo\.pt cannot be written \("):
        export_population(population, blocked / "zoo.pt", task=POINT, eval_seed=1)
    population.collector.shutdown()
