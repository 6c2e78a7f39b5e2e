"""A scripted, faulty OpenAI-compatible VLM server on 127.0.0.1 for whole `generate` runs.

It answers /v1/chat/completions for the `container_block` scene (o1 red cube, o2 container,
o3 blue cup, o4 green cube) from the request's response_format name (the stage), like the
server of tests/planner/test_openai_backend.py. `faults` maps a fault kind to the fraction of
requests (seeded draw per request) that get it instead of a good answer:

    5xx           HTTP 503 (the client retries, then the world's reply is an error)
    timeout       the reply comes after `stall_s` (longer than the client's timeout)
    malformed     200 with text that is not JSON
    truncated     200 with the good JSON cut in half
    hallucinated  plan stage: the forward step moves object o9 (not in the scene)
    not_lifo      plan stage: the reverse plan does not undo the forward plan

`schedule` maps a stage to a list of fault kinds (None = a good answer) cycled over that stage's
requests, for runs that must see every kind early. `disappear_after=N`: the server closes its
socket after N requests (connections refused after).
"""

from __future__ import annotations

import json
import random
import threading
import time
import vlm_http

KINDS = ("5xx", "timeout", "malformed", "truncated", "hallucinated", "not_lifo")
PLAN_ONLY = ("hallucinated", "not_lifo")

GROUNDING = {"objects": [
    {"id": "o1", "name": "red cube", "shape": "cuboid", "articulation": "none", "state": "n/a", "on": "table"},
    {"id": "o2", "name": "red container", "shape": "open box", "articulation": "none", "state": "n/a", "on": "table"},
    {"id": "o3", "name": "blue cup", "shape": "cylinder", "articulation": "none", "state": "n/a", "on": "table"},
    {"id": "o4", "name": "green cube", "shape": "cuboid", "articulation": "none", "state": "n/a", "on": "table"}]}


def _step(skill, obj, dest, rel, text, demo=""):
    return {"skill": skill, "obj": obj, "dest": dest, "demo_ids": [demo] if demo else [], "relevant": rel,
            "text": text}


PLAN = {"task": {"task_id": "container_block", "instruction": "put the red cube in the container",
                 "reason": "the cube is on the table"},
        "forward": [_step("pick_place", "o1", "o2", ["o1", "o2"], "put the red cube in the container",
                          "pick_place-container_block-forward0-s100w0")],
        "reverse": [_step("pick_place", "o1", "initial", ["o1"], "put the red cube back where it was",
                          "pick_place-container_block-reverse0-s100w0")]}
HALLUCINATED = json.loads(json.dumps(PLAN))
HALLUCINATED["forward"][0]["obj"] = "o9"
NOT_LIFO = json.loads(json.dumps(PLAN))
NOT_LIFO["reverse"] = [_step("pick_place", "o3", "initial", ["o3"], "put the blue cup back",
                             "pick_place-container_block-reverse0-s100w0")]

GOOD = {"grounding": json.dumps(GROUNDING), "plan": json.dumps(PLAN),
        "vqa_question": json.dumps({"question": "Is the red cube inside the container?"}),
        "vqa_answer": json.dumps({"answer": "Yes, the red cube is inside the container."}),
        "decision": json.dumps({"verdict": "true"})}


class FaultyServer:
    """The server; `injected[kind]` counts faults sent, `requests` counts all requests."""

    def __init__(self, faults: dict[str, float] | None = None, *, schedule: dict[str, list] | None = None,
                 seed: int = 0, stall_s: float = 1.5, disappear_after: int | None = None):
        self.faults = dict(faults or {})
        self.schedule = dict(schedule or {})
        self.stage_n: dict[str, int] = {}
        self.rng = random.Random(seed)
        self.stall_s = stall_s
        self.disappear_after = disappear_after
        self.lock = threading.Lock()
        self.requests = 0
        self.injected = {k: 0 for k in KINDS}
        self.gone = threading.Event()
        srv = self

        class Handler(vlm_http.Handler):
            def do_POST(self):
                body, stage = self.request_json()
                status, text, delay = srv._answer(stage)
                if srv.gone.is_set():       # gone: kept-alive connections die too, with no reply
                    self.close_connection = True
                    return
                time.sleep(delay)
                vlm_http.send(self, status, text)

        self.httpd, self.url = vlm_http.serve(Handler)

    def _answer(self, stage: str):
        with self.lock:
            self.requests += 1
            n = self.requests
            kind = None
            k_stage = self.stage_n.get(stage, 0)
            self.stage_n[stage] = k_stage + 1
            if stage in self.schedule:
                kind = self.schedule[stage][k_stage % len(self.schedule[stage])]
            for k, rate in self.faults.items() if kind is None else ():
                if (k not in PLAN_ONLY or stage == "plan") and self.rng.random() < rate:
                    kind = k
                    break
            if kind:
                self.injected[kind] += 1
        if self.disappear_after is not None and n >= self.disappear_after and not self.gone.is_set():
            self.gone.set()
            threading.Thread(target=self.close, daemon=True).start()
        good = GOOD[stage]
        if kind == "5xx":
            return 503, "injected: service unavailable", 0.0
        if kind == "timeout":
            return 200, good, self.stall_s
        if kind == "malformed":
            return 200, "Sure! Here is the answer: {not json", 0.0
        if kind == "truncated":
            return 200, good[: len(good) // 2], 0.0
        if kind == "hallucinated":
            return 200, json.dumps(HALLUCINATED), 0.0
        if kind == "not_lifo":
            return 200, json.dumps(NOT_LIFO), 0.0
        return 200, good, 0.0

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()
