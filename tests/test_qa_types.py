"""The QA core's types: score_session computes and writes nothing, write_outputs writes it, run_qa is the two."""
import ast
import dataclasses
import hashlib
from pathlib import Path
from typing import Any

import pytest
from test_qa import make_scene_session

from sportspose.protocols.errors import InputError
from sportspose.protocols.session import load_session
from sportspose.qa.validation import report, workbench
from sportspose.qa.validation.workbench import QAResult, QAScores, run_qa, score_session, write_outputs

ROOT = Path(__file__).resolve().parents[1]


def _tree(root):
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(Path(root).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root, _ = make_scene_session(tmp_path_factory.mktemp("s") / "session", gap_fraction=0.05)
    return root


def test_score_session_writes_nothing_and_write_outputs_writes_what_run_qa_writes(scene, tmp_path):
    before = _tree(scene.parent)
    scores = score_session(load_session(scene), progress=False)
    assert _tree(scene.parent) == before                       # nothing written, inputs untouched
    assert type(scores) is QAScores and scores.verdict.passed
    files = write_outputs(scores, tmp_path / "two_steps")
    result = run_qa(scene, tmp_path / "run_qa", progress=False)
    assert isinstance(result, QAResult) and result.out_dir == tmp_path / "run_qa"
    assert list(files) == list(result.files) == ["per_activity", "per_joint", "protocol_fit", "report"]
    assert _tree(tmp_path / "two_steps") == _tree(tmp_path / "run_qa")          # byte for byte
    # run_qa's result is the scores plus where they went.
    for f in dataclasses.fields(QAScores):
        assert getattr(result, f.name) is not None or getattr(scores, f.name) is None, f.name
    assert result.table2 == scores.table2 and result.verdict == scores.verdict


def test_score_session_refuses_a_trial_left_without_markerless_joints(scene, tmp_path):
    session = load_session(scene)
    trial = session.trials_of_kind("evaluation")[0]
    stripped = dataclasses.replace(trial, poses3d=None, keypoints2d=None)
    session = dataclasses.replace(session, trials=tuple(stripped if t.name == trial.name else t
                                                        for t in session.trials))
    with pytest.raises(InputError, match=rf"trial {trial.name} gives neither poses3d nor keypoints2d"):
        score_session(session, progress=False)
    with pytest.raises(InputError, match=rf"trial {trial.name} gives neither poses3d nor keypoints2d"):
        run_qa(session, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()                     # refused before anything was written


# The result types hold no field typed object, bare dict or bare tuple (each says what it holds).
@pytest.mark.parametrize("cls", [workbench.QAScores, workbench.QAResult, workbench.TrialQA,
                                 workbench.TrialMarkers, report.Verdict, report.Check])
def test_result_fields_are_typed(cls):
    for f in dataclasses.fields(cls):
        assert f.type not in (object, dict, tuple, list, Any, "object", "dict", "tuple", "list", "Any"), (
            f"{cls.__name__}.{f.name}: {f.type}")


def test_every_function_of_the_qa_core_is_annotated():
    missing = []
    paths = sorted((ROOT / "qa" / "validation").glob("*.py")) + [ROOT / "qa" / "cli" / "qa_cmd.py"]
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                args = node.args.posonlyargs + node.args.args + node.args.kwonlyargs
                args += [a for a in (node.args.vararg, node.args.kwarg) if a is not None]
                bare = [a.arg for a in args if a.annotation is None and a.arg not in ("self", "cls")]
                if bare or node.returns is None:
                    missing.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name}")
    assert missing == []
