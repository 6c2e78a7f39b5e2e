"""episodes.EpisodeMeta: a recording's metadata in the episode format's contract, and its manifest row
derived from the same fields."""

from radar_mjx.datasets.episode.model import REQUIRED_META, validate_meta
from radar_mjx.episodes import MANIFEST_KEYS, EpisodeMeta, objects_meta, versions
from radar_mjx.envs import tasks
from radar_mjx.records import Pending, Span, Verdict

TASK = tasks.get_task("container_block")
META_KEYS = ["kind", "task", "skills", "text", "world", "seed", "loop_index", "fsm_path", "engine", "versions", "vqa",
             "subtask_vqa", "subtask_ground_truth", "ground_truth", "objects", "relevant_ids", "executor", "vlm",
             "predicate_record"]


def _meta(**kw) -> EpisodeMeta:
    p = Pending(kind="forward", start_chunk=3, verdicts=(Verdict("q1?", "Yes.", True, True), Verdict("q2?", "No.", False, True)),
                truths=(True, False), texts=("put it in", "and back"), skills=("pick_place", "pick_place"),
                relevant=frozenset({2, 1}), fsm_path=("A", "B", "C", "D"), loop=1,
                spans=(Span(0, "pick_place", "block", "container", 0, 40), Span(1, "pick_place", "block", "initial", 40)),
                plan_ref=[[0.1, 0.2, 0.3]], task_id="")
    return EpisodeMeta.of(p, task=TASK.id, world=7, seed=3, engine="cpu", versions=versions(),
                          objects=objects_meta(TASK), executor="retarget", vlm="scene-oracle", hold_steps=25,
                          dtype="float64", **kw)


def test_metadata_keys_order_and_values():
    """The same keys in the same order as the factory wrote before EpisodeMeta, the format's required
    ones among them, and what each is made of (last verdict, closed spans only, all-of verdicts)."""
    m = _meta().to_meta()
    assert list(m) == META_KEYS + ["episode_index"]
    assert set(REQUIRED_META) <= set(m)
    validate_meta(m)
    assert m["vqa"] == {"question": "q2?", "answer": "No.", "verdict": False} and m["ground_truth"] is False
    assert m["text"] == "put it in; and back" and m["relevant_ids"] == [1, 2] and m["task"] == TASK.id
    assert m["predicate_record"]["spans"] == [{"goal_index": 0, "skill": "pick_place", "obj": "block",
                                               "dest": "container", "start_step": 0, "num_steps": 40}]
    assert m["subtask_vqa"][0] == {"question": "q1?", "answer": "Yes.", "verdict": True, "received": True}


def test_scene_key_only_for_scene_runs_and_manifest_row_from_the_same_fields():
    """A scene file adds `scene` before episode_index; the manifest row's shared keys equal the metadata's."""
    meta = _meta(scene="[scene]\n")
    m = meta.to_meta()
    assert list(m)[-2:] == ["scene", "episode_index"]
    row = meta.manifest_row()
    assert list(row) == list(MANIFEST_KEYS)
    for k in set(row) & set(m):
        assert row[k] == m[k], k
    assert row["verdict"] is False and row["vqa_received"] is True
