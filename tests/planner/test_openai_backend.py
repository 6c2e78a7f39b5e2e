"""The `openai` backend against a scripted OpenAI-compatible server on 127.0.0.1.

The server (stdlib http.server, one thread per request) answers /v1/chat/completions from a
script keyed by the request's response_format name, logs every request body and header, and
can fail, stall or hold requests at a barrier (which only opens if a whole batch is in flight
at once, i.e. the client sent the stage as one concurrent round).
"""

import base64
import io
import json
import threading
import time
import numpy as np
import pytest
import vlm_http
from planner_worlds import task_worlds

pytest.importorskip("openai")
from PIL import Image

from radar_mjx.planner import Planner, PlannerConfig, make_backend, schema, vqa_checks, world_states
from radar_mjx.planner.openai_backend import OpenAIBackend, OpenAIConfig
from radar_mjx.planner.propose import ProposalConfig

W = 8
GROUNDING = {"objects": [
    {"id": "o1", "name": "red block", "shape": "cuboid", "articulation": "none", "state": "n/a", "on": "table"},
    {"id": "o2", "name": "green target", "shape": "flat square", "articulation": "none", "state": "n/a", "on": "table"},
    {"id": "o3", "name": "blue block", "shape": "cuboid", "articulation": "none", "state": "n/a", "on": "table"},
    {"id": "o4", "name": "yellow cup", "shape": "cylinder", "articulation": "none", "state": "n/a", "on": "table"}]}


def _step(skill, obj, dest, rel, text):
    return {"skill": skill, "obj": obj, "dest": dest, "demo_ids": [], "relevant": rel, "text": text}


GOOD_PLAN = {"task": {"task_id": "push_block", "instruction": "push the red block onto the green target",
                      "reason": "the block is not on the target"},
             "forward": [_step("push", "o1", "o2", ["o1", "o2"], "push the red block onto the green target")],
             "reverse": [_step("push", "o1", "initial", ["o1"], "push the red block back to where it started")]}
HALLUCINATED = json.loads(json.dumps(GOOD_PLAN))
HALLUCINATED["forward"][0]["obj"] = "o9"
NOT_LIFO = json.loads(json.dumps(GOOD_PLAN))
NOT_LIFO["reverse"] = [_step("push", "o1", "o2", ["o1", "o2"], "push it again")]
BAD_PLANS = [json.dumps(GOOD_PLAN)[:70], json.dumps(HALLUCINATED), json.dumps(NOT_LIFO)]


class Script:
    """Default answers per stage; tests override `hooks[stage](n, body) -> (status, text, delay_s)`."""

    def __init__(self):
        self.hooks = {}
        self.barriers = {}

    def __call__(self, stage, n, body):
        if stage in self.barriers and n < self.barriers[stage].parties:
            try:
                self.barriers[stage].wait(timeout=5)
            except threading.BrokenBarrierError:
                return 500, "barrier broken: requests were not concurrent", 0.0
        if stage in self.hooks:
            r = self.hooks[stage](n, body)
            if r is not None:
                return r
        text = {"grounding": json.dumps(GROUNDING), "plan": json.dumps(GOOD_PLAN),
                "vqa_question": json.dumps({"question": "Is the red block sitting on the green target, or off it?"}),
                "vqa_answer": json.dumps({"answer": "Yes, the red block sits on the green target."}),
                "decision": json.dumps({"verdict": "true"})}[stage]
        return 200, text, 0.0


class Server:
    def __init__(self, script):
        self.script, self.log, self.counts, self.lock = script, [], {}, threading.Lock()
        srv = self

        class Handler(vlm_http.Handler):
            def do_POST(self):
                body, stage = self.request_json()
                with srv.lock:
                    n = srv.counts.get(stage, 0)
                    srv.counts[stage] = n + 1
                    headers = {k.lower(): v for k, v in self.headers.items()}
                    srv.log.append({"stage": stage, "n": n, "body": body, "headers": headers, "t": time.perf_counter()})
                status, text, delay = srv.script(stage, n, body)
                time.sleep(delay)
                vlm_http.send(self, status, text)

        self.httpd, self.url = vlm_http.serve(Handler)

    def requests(self, stage):
        return [r for r in self.log if r["stage"] == stage]

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    s = Server(Script())
    yield s
    s.close()


@pytest.fixture(scope="module")
def scene():
    tw = task_worlds("push_block", W, walk=False)
    rng = np.random.default_rng(0)
    imgs = rng.integers(0, 256, (W, 24, 32, 3), dtype=np.uint8)
    marks = rng.uniform(0, 24, (W, 4, 2)).astype(np.float32)
    return tw, imgs, marks


def _planner(server, attempts=3, **kw):
    cfg = dict(base_url=server.url, model="test-vlm", api_key="test-key", max_concurrency=16, timeout_s=2.0,
               max_retries=2, draw_marks=False)
    cfg.update(kw)
    return Planner(OpenAIBackend(OpenAIConfig(**cfg)),
                   config=PlannerConfig(max_plan_attempts=attempts, proposal=ProposalConfig(epsilon=0.0)))


def _states(scene):
    tw, imgs, marks = scene
    return world_states(tw.info, tw.init, range(W), images=imgs, marks=marks, tasks=("push_block",))


def _checks(scene):
    tw, imgs, _ = scene
    sub = tw.task.forward[0]
    return vqa_checks(tw.info, tw.ro, tw.init, range(W), ["push the red block onto the green target"] * W,
                      [(sub,)] * W, images=imgs)


def _image(url):
    assert url.startswith("data:image/png;base64,")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))


def test_one_round_per_stage_and_bad_plans_are_replanned(server, scene):
    """8 worlds: one concurrent ground round, one plan round in which a truncated, a
    hallucinated-object and a non-LIFO plan are refused, one re-plan round of those 3; then
    a VQA round of one (deduplicated) question, 8 answers, 8 decodes."""
    script = server.script
    script.barriers = {"grounding": threading.Barrier(W), "plan": threading.Barrier(W)}
    script.hooks["plan"] = lambda n, body: (200, BAD_PLANS[n], 0.0) if n < 3 else None
    with _planner(server) as pl:
        rnd = pl.plan_round(_states(scene))
        assert all(o.ok for o in rnd.outcomes), [o.reasons for o in rnd.outcomes]
        assert [(r.stage, r.attempt, r.requests) for r in rnd.rounds] == [
            ("ground", 1, W), ("plan", 1, W), ("plan", 2, 3)]
        assert rnd.rounds[1].rejections == {"truncated_json": 1, "unknown_object": 1, "not_lifo": 1}
        replanned = [o for o in rnd.outcomes if o.attempts == 2]
        assert len(replanned) == 3
        assert sorted(o.reasons[0].split(":")[1].strip() for o in replanned) == [
            "not_lifo", "truncated_json", "unknown_object"]
        p = rnd.outcomes[0].plan
        assert p.forward_subtasks[0].obj == "red_cube" and p.forward[0].mask == (1, 2)
        assert p.mode == "atomic_clutter"
        second = server.requests("plan")[W:]
        assert all("Your previous reply was refused" in r["body"]["messages"][-1]["content"][0]["text"]
                   for r in second)

        v = pl.vqa_round(_checks(scene))
        assert all(o.verdict and o.received for o in v.outcomes)
        assert [(r.stage, r.requests) for r in v.rounds] == [("vqa_question", 1), ("vqa_answer", W), ("decode", W)]
    assert all(r["body"]["messages"] for r in server.log)


def test_requests_carry_the_json_schema_and_png_images(server, scene):
    """Every request names the model, temperature 0, a token cap and the stage's strict JSON
    schema; images are PNG data URLs of exactly the world's pixels; marks are in the text."""
    with _planner(server) as pl:
        pl.plan_round(_states(scene)[:2])
        pl.vqa_round(_checks(scene)[:2])
    _, imgs, marks = scene
    for r in server.log:
        b = r["body"]
        name = r["stage"]
        assert b["response_format"] == schema.response_format(name)
        assert b["model"] == "test-vlm" and b["temperature"] == 0.0 and b["max_tokens"] > 0
        assert r["headers"]["authorization"] == "Bearer test-key"
    grounding = server.requests("grounding")
    assert len(grounding) == 2
    seen = set()
    for req in grounding:      # requests run concurrently: match each to its world by the image
        g = req["body"]["messages"]
        assert g[0]["role"] == "system" and "JSON" in g[0]["content"]
        text, image = g[1]["content"]
        assert text["type"] == "text" and image["type"] == "image_url"
        got = _image(image["image_url"]["url"])
        w = [i for i in range(2) if np.array_equal(got, imgs[i])]
        assert len(w) == 1, "the image is not exactly one world's pixels"
        seen.add(w[0])
        for k in range(marks.shape[1]):
            x, y = np.round(marks[w[0], k]).astype(int)
            assert f"- o{k + 1}: centre at x={x}, y={y}" in text["text"], text["text"]
    assert seen == {0, 1}
    ans = server.requests("vqa_answer")[0]["body"]["messages"][1]["content"]
    assert ans[0]["type"] == "text" and "Question: Is the red block" in ans[0]["text"]
    assert any(np.array_equal(_image(ans[1]["image_url"]["url"]), imgs[i]) for i in range(2))
    q = server.requests("vqa_question")[0]["body"]["messages"][1]["content"]
    assert isinstance(q, str) and q.endswith("Command: push the red block onto the green target ->")


def test_marks_are_drawn_on_the_grounding_image_when_asked(server, scene):
    """draw_marks=True sends the image with the segment ids drawn on it."""
    with _planner(server, draw_marks=True) as pl:
        pl.plan_round(_states(scene)[:1])
    got = _image(server.requests("grounding")[0]["body"]["messages"][1]["content"][1]["image_url"]["url"])
    assert got.shape == scene[1][0].shape and not np.array_equal(got, scene[1][0])


def test_5xx_is_retried_and_counted(server, scene):
    """A 503 on the first two grounding requests is retried by the client; worlds still plan."""
    server.script.hooks["grounding"] = lambda n, body: (503, "overloaded", 0.0) if n < 2 else None
    with _planner(server) as pl:
        rnd = pl.plan_round(_states(scene)[:4])
    assert all(o.ok for o in rnd.outcomes)
    assert len(server.requests("grounding")) == 6
    assert sum(r["headers"].get("x-stainless-retry-count") == "1" for r in server.requests("grounding")) == 2
    assert rnd.rounds[0].retries == 2 and rnd.rounds[0].errors == {}


def test_timeout_is_retried(server, scene):
    """An answer that stalls past the client timeout is retried and then succeeds."""
    server.script.hooks["vqa_answer"] = lambda n, body: (200, json.dumps({"answer": "Yes."}), 1.5) if n == 0 else None
    with _planner(server, timeout_s=0.5) as pl:
        v = pl.vqa_round(_checks(scene)[:3])
    assert all(o.received and o.verdict for o in v.outcomes)
    assert v.rounds[1].retries == 1
    assert max(int(r["headers"].get("x-stainless-retry-count", 0)) for r in server.requests("vqa_answer")) == 1


def test_persistent_failures_become_reasons_not_exceptions(server, scene):
    """A server that always fails the plan stage leaves worlds unplanned with the counted
    reason; an exhausted timeout and a hard budget give 'timeout' and 'budget' verdict failures."""
    server.script.hooks["plan"] = lambda n, body: (500, "boom", 0.0)
    with _planner(server, attempts=2, max_retries=1) as pl:
        rnd = pl.plan_round(_states(scene)[:3])
    assert not any(o.ok for o in rnd.outcomes)
    assert all(o.reasons == ("plan: http_500", "plan: http_500") and o.attempts == 2 for o in rnd.outcomes)
    assert [r.errors for r in rnd.rounds if r.stage == "plan"] == [{"http_500": 3}, {"http_500": 3}]

    server.script.hooks["vqa_answer"] = lambda n, body: (200, json.dumps({"answer": "Yes."}), 1.0)
    with _planner(server, timeout_s=0.3, max_retries=0) as pl:
        v = pl.vqa_round(_checks(scene)[:2])
    assert all(not o.received and not o.verdict and o.reason == "vqa_answer: timeout" for o in v.outcomes)
    with _planner(server, timeout_s=5.0, budget_s=0.3, max_retries=0) as pl:
        v = pl.vqa_round(_checks(scene)[:2])
    assert all(not o.received and o.reason == "vqa_answer: budget" for o in v.outcomes)
    assert pl.log.summary()["vqa_answer"]["errors"] == {"budget": 2}


def test_unreachable_server_gives_connection_errors(scene):
    """No server on the port: every world's verdict is missing with reason 'connection'."""
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    backend = OpenAIBackend(OpenAIConfig(base_url=f"http://127.0.0.1:{port}/v1", model="m", api_key="k",
                                         max_retries=0, timeout_s=1.0))
    with Planner(backend) as pl:
        v = pl.vqa_round(_checks(scene)[:2])
        rnd = pl.plan_round(_states(scene)[:2])
    assert all(o.reason == "vqa_question: connection" and not o.received for o in v.outcomes)
    assert all(not o.ok and o.reasons[-1] == "ground: connection" for o in rnd.outcomes)


def test_hedged_or_malformed_vqa_replies_are_false(server, scene):
    """A decoder reply that is not exactly true/false is False (received, unparsed); a
    malformed answer leaves the verdict missing with the reason."""
    server.script.hooks["decision"] = lambda n, body: (200, "probably true", 0.0) if n == 0 else None
    server.script.hooks["vqa_answer"] = lambda n, body: (200, '{"answer": ', 0.0) if n == 0 else None
    with _planner(server) as pl:
        v = pl.vqa_round(_checks(scene)[:3])
    outs = sorted(v.outcomes, key=lambda o: (o.received, o.verdict))
    assert not outs[0].received and "truncated_json" in outs[0].reason
    assert outs[1].received and not outs[1].verdict and "not exactly true/false" in outs[1].reason
    assert outs[2].received and outs[2].verdict
    assert v.rounds[1].rejections == {"truncated_json": 1} and v.rounds[2].rejections == {"unparsed_decision": 1}


def test_settings_come_from_the_environment(monkeypatch):
    """base URL and model from RADAR_VLM_URL / RADAR_VLM_MODEL; a local URL needs no key;
    a missing model names the flag and the variable."""
    monkeypatch.setenv("RADAR_VLM_URL", "http://127.0.0.1:9/v1")
    monkeypatch.setenv("RADAR_VLM_MODEL", "qwen-vl")
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    b = make_backend("openai")
    assert (b.config.base_url, b.config.model, b.config.api_key) == ("http://127.0.0.1:9/v1", "qwen-vl", "EMPTY")
    monkeypatch.delenv("RADAR_VLM_MODEL")
    with pytest.raises(ValueError, match="--vlm-model.*RADAR_VLM_MODEL"):
        make_backend("openai")
    with pytest.raises(ValueError, match="known: openai, scene-oracle"):
        make_backend("gpt-17")
    with pytest.raises(ValueError, match="max_concurrency"):
        OpenAIConfig(max_concurrency=0)
