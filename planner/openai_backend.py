"""`openai`: any OpenAI-compatible chat-completions server (vLLM, SGLang, Ollama, OpenAI).

One stage call sends one request per world, all at once, bounded by an asyncio.Semaphore
(`max_concurrency`, about the server's max batch) so the server batches them; images travel
as base64 data URLs; every request asks for `response_format` = the stage's JSON Schema
(strict). Failures become per-world `Reply(text=None, error=reason)`, never exceptions:

    timeout      the HTTP attempt ran past `timeout_s` (after the SDK's retries)
    connection   the server could not be reached (after the SDK's retries)
    http_<code>  the server answered with an error status (5xx after retries, 4xx at once)
    budget       the request (retries and back-off included) ran past `budget_s`
    refusal      the model refused
    no_image     the stage needs an image and the world came without one

Retries are the SDK's (`max_retries`; 408/409/429/5xx, timeouts and connection errors,
exponential back-off 0.5 s .. 8 s with jitter, honouring Retry-After); `budget_s` is a hard
wall-clock cap on top (asyncio.wait_for). Settings come from arguments or the environment:
RADAR_VLM_URL (base URL, e.g. http://127.0.0.1:8000/v1), RADAR_VLM_MODEL, OPENAI_API_KEY
(local servers ignore the key; 'EMPTY' is sent when none is set and a base URL is given).
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import time
from collections.abc import Sequence

import numpy as np

from radar_mjx.planner import images, schema
from radar_mjx.planner.backend import (AnswerRequest, DecodeRequest, GroundRequest, PlanRequest, QuestionRequest,
                                       Reply, register_backend)
from radar_mjx.planner.templates import load_prompt

ENV_URL, ENV_MODEL, ENV_KEY = "RADAR_VLM_URL", "RADAR_VLM_MODEL", "OPENAI_API_KEY"


@dataclasses.dataclass(frozen=True)
class OpenAIConfig:
    """Client settings (None = from the environment; see module docstring).

    max_concurrency: requests in flight at once. timeout_s: per HTTP attempt (s).
    max_retries: SDK retries per request. budget_s: wall-clock cap per request, retries included.
    temperature: sampling temperature (0 = greedy). *_tokens: completion caps per stage.
    image_format: png | jpeg. draw_marks: draw segment ids on the grounding image.
    max_candidates: candidate tasks listed in the plan prompt (the best-ranked ones).
    """

    base_url: str | None = None
    model: str | None = None
    api_key: str | None = None
    max_concurrency: int = 16
    timeout_s: float = 30.0
    max_retries: int = 2
    budget_s: float = 120.0
    temperature: float = 0.0
    plan_tokens: int = 1500
    ground_tokens: int = 800
    short_tokens: int = 200
    image_format: str = "png"
    draw_marks: bool = True
    max_candidates: int = 16

    def __post_init__(self):
        if self.max_concurrency < 1:
            raise ValueError(f"max_concurrency must be >= 1, got {self.max_concurrency}")
        if self.timeout_s <= 0 or self.budget_s <= 0:
            raise ValueError(f"timeout_s and budget_s must be positive, got {self.timeout_s}, {self.budget_s}")
        if self.max_retries < 0:
            raise ValueError(f"max_retries must be >= 0, got {self.max_retries}")
        if self.image_format not in ("png", "jpeg"):
            raise ValueError(f"image_format must be 'png' or 'jpeg', got {self.image_format!r}")

    def resolved(self) -> "OpenAIConfig":
        """Fill base_url / model / api_key from the environment; ValueError names what is missing."""
        url = self.base_url or os.environ.get(ENV_URL) or None
        model = self.model or os.environ.get(ENV_MODEL) or None
        key = self.api_key or os.environ.get(ENV_KEY) or ("EMPTY" if url else None)
        if not model:
            raise ValueError(f"the openai VLM backend needs a model: pass --vlm-model (model=) or set {ENV_MODEL}")
        if not key:
            raise ValueError(f"no API key: set {ENV_KEY}, or pass --vlm-url (base_url=) for a local server "
                             f"(or set {ENV_URL})")
        return dataclasses.replace(self, base_url=url, model=model, api_key=key)


class VlmUnreachable(RuntimeError):
    """The server at the configured URL did not answer a probe; the message names the URL and the cause."""


def probe(config: OpenAIConfig, timeout_s: float = 10.0) -> list[str]:
    """One GET of ``{base_url}/models`` (no retries): the models the server lists.

    Called once before a run so that a wrong URL, a server that is down, or one that accepts the
    connection but never answers ends the command at once with a clear message instead of a run that
    waits on retries. A server without a /models route (404/405) counts as reachable and lists none.

    Raises:
      VlmUnreachable: connection refused, DNS failure, no answer within ``timeout_s``, or an HTTP
        error other than 404/405 (401: the API key), naming the URL and the cause; also when the
        server lists models and ``config.model`` is not among them.
    """
    import socket
    import urllib.error
    import urllib.request

    c = config.resolved()
    if not c.base_url:
        return []            # the SDK's default endpoint (api.openai.com): not probed
    url = c.base_url.rstrip("/") + "/models"
    req = urllib.request.Request(url, headers={"Authorization": f"Bearer {c.api_key}"})
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as resp:
            body = resp.read(1 << 20)
    except urllib.error.HTTPError as e:
        if e.code in (404, 405):
            return []
        raise VlmUnreachable(f"VLM server at {c.base_url} answered GET /models with HTTP {e.code} "
                             f"{e.reason}" + (" (check OPENAI_API_KEY)" if e.code in (401, 403) else "")) from None
    except (socket.timeout, TimeoutError):
        raise VlmUnreachable(f"VLM server at {c.base_url} accepted the connection but sent no answer within "
                             f"{timeout_s:g} s") from None
    except urllib.error.URLError as e:
        cause = e.reason
        if isinstance(cause, (socket.timeout, TimeoutError)):
            raise VlmUnreachable(f"VLM server at {c.base_url}: no answer within {timeout_s:g} s") from None
        raise VlmUnreachable(f"cannot reach the VLM server at {c.base_url}: {getattr(cause, 'strerror', None) or cause}") from None
    except (ConnectionError, OSError) as e:
        raise VlmUnreachable(f"cannot reach the VLM server at {c.base_url}: {e.strerror or e}") from None
    try:
        models = [str(m.get("id")) for m in json.loads(body).get("data", []) if isinstance(m, dict)]
    except (ValueError, AttributeError):
        return []            # an answer that is not a model list: reachable, nothing to check
    if models and c.model not in models:
        shown = ", ".join(models[:8]) + (" ..." if len(models) > 8 else "")
        raise VlmUnreachable(f"VLM server at {c.base_url} does not serve model {c.model!r} (it lists: {shown})")
    return models


def _error_reason(e: BaseException) -> str:
    import openai

    if isinstance(e, asyncio.TimeoutError):
        return "budget"
    if isinstance(e, openai.APITimeoutError):
        return "timeout"
    if isinstance(e, openai.APIConnectionError):
        return "connection"
    if isinstance(e, openai.APIStatusError):
        return f"http_{e.status_code}"
    return f"error_{type(e).__name__}"


def _image_part(rgb: np.ndarray, fmt: str) -> dict:
    return {"type": "image_url", "image_url": {"url": images.data_url(rgb, fmt)}}


@register_backend("openai")
class OpenAIBackend:
    """OpenAI-compatible HTTP backend (see module docstring)."""

    name = "openai"
    needs_images = True

    def __init__(self, config: OpenAIConfig | None = None, *, client=None, **kwargs):
        if config is not None and kwargs:
            raise ValueError("pass either config= or keyword settings, not both")
        self.config = (config or OpenAIConfig(**kwargs)).resolved()
        self._client = client
        self._sem: asyncio.Semaphore | None = None

    def _get_client(self):
        if self._client is None:
            import openai

            c = self.config
            self._client = openai.AsyncOpenAI(base_url=c.base_url, api_key=c.api_key, timeout=c.timeout_s,
                                              max_retries=c.max_retries)
        if self._sem is None:
            self._sem = asyncio.Semaphore(self.config.max_concurrency)
        return self._client

    async def _one(self, system: str, content: list[dict] | str, fmt: str, max_tokens: int) -> Reply:
        client = self._get_client()
        messages = ([{"role": "system", "content": system}] if system else []) + [{"role": "user", "content": content}]
        c = self.config
        async with self._sem:
            t0 = time.perf_counter()
            try:
                raw = await asyncio.wait_for(client.chat.completions.with_raw_response.create(
                    model=c.model, messages=messages, temperature=c.temperature, max_tokens=max_tokens,
                    response_format=schema.response_format(fmt)), c.budget_s)
                completion = raw.parse()
            except Exception as e:   # noqa: BLE001 -- every failure becomes this world's reason
                return Reply(None, _error_reason(e), time.perf_counter() - t0)
            dt = time.perf_counter() - t0
            retries = int(getattr(raw, "retries_taken", 0))
        if not completion.choices:
            return Reply("", "", dt, retries)
        msg = completion.choices[0].message
        if getattr(msg, "refusal", None):
            return Reply(None, "refusal", dt, retries)
        return Reply(msg.content or "", "", dt, retries)

    async def _gather(self, coros) -> list[Reply]:
        return list(await asyncio.gather(*coros))

    # --- stages ------------------------------------------------------------------------------

    async def ground(self, reqs: Sequence[GroundRequest]) -> list[Reply]:
        p = load_prompt("grounding")

        async def one(r: GroundRequest) -> Reply:
            w = r.world
            if w.image is None:
                return Reply(None, "no_image")
            h, wd = w.image.shape[:2]
            lines = []
            for k, sid in enumerate(r.segments):
                if w.marks is not None and np.all(np.isfinite(w.marks[k])):
                    x, y = w.marks[k]
                    lines.append(f"- {sid}: centre at x={int(round(x))}, y={int(round(y))}")
                else:
                    lines.append(f"- {sid}")
            img = w.image
            if self.config.draw_marks and w.marks is not None:
                img = images.annotate(img, w.marks, list(r.segments))
            system, user = p.render(width=str(wd), height=str(h), segments="\n".join(lines),
                                    feedback=_feedback(r.feedback))
            return await self._one(system, [{"type": "text", "text": user}, _image_part(img, self.config.image_format)],
                                   "grounding", self.config.ground_tokens)

        return await self._gather(one(r) for r in reqs)

    async def plan(self, reqs: Sequence[PlanRequest]) -> list[Reply]:
        p, prop = load_prompt("plan"), load_prompt("propose")

        async def one(r: PlanRequest) -> Reply:
            cands = "\n".join(f"{i + 1}. {c.task_id}: {c.instruction} [{c.successes}/{c.attempts}]"
                              for i, c in enumerate(r.candidates[:self.config.max_candidates]))
            _, proposal = prop.render(candidates=cands, open=OPEN_TASKS if r.world.open_tasks else "")
            objects = r.world.info.objects
            grounding = [dict(o, affords=list(objects[schema.segment_index(o["id"])].tags))
                         for o in r.grounding.to_dict()["objects"]]
            system, user = p.render(grounding="\n".join(json.dumps(o) for o in grounding),
                                    proposal=proposal, demos=_demo_text(r), feedback=_feedback(r.feedback))
            content: list[dict] = [{"type": "text", "text": user}]
            if r.world.image is not None:
                content.append(_image_part(r.world.image, self.config.image_format))
            return await self._one(system, content, "plan", self.config.plan_tokens)

        return await self._gather(one(r) for r in reqs)

    async def vqa_question(self, reqs: Sequence[QuestionRequest]) -> list[Reply]:
        p = load_prompt("question")
        return await self._gather(
            self._one(*p.render(command=r.check.command), "vqa_question", self.config.short_tokens) for r in reqs)

    async def vqa_answer(self, reqs: Sequence[AnswerRequest]) -> list[Reply]:
        p = load_prompt("answer")

        async def one(r: AnswerRequest) -> Reply:
            c = r.check
            if c.image is None:
                return Reply(None, "no_image")
            parts = []
            if c.init_image is not None:
                ctx = "The first picture shows the scene before the robot acted, the second after."
                parts.append(_image_part(c.init_image, self.config.image_format))
            else:
                ctx = "The picture shows the scene after the robot acted."
            parts.append(_image_part(c.image, self.config.image_format))
            system, user = p.render(context=ctx, question=r.question)
            return await self._one(system, [{"type": "text", "text": user}] + parts, "vqa_answer",
                                   self.config.short_tokens)

        return await self._gather(one(r) for r in reqs)

    async def decode(self, reqs: Sequence[DecodeRequest]) -> list[Reply]:
        p = load_prompt("decode")
        return await self._gather(
            self._one(*p.render(command=r.check.command, question=r.question, answer=r.answer), "decision",
                      self.config.short_tokens) for r in reqs)

    async def aclose(self) -> None:
        if self._client is not None:
            await self._client.close()
            self._client = None
        self._sem = None


OPEN_TASKS = ("\n\nThis scene also lets you propose a task of your own: any chain of one to three steps of the "
              "skills below over the objects that afford them (for example put a graspable object into a container, "
              "then stack another on a block), whose every step is possible after the ones before it. Then give it a "
              "short id and say why it is worth practising; its goal is checked from the relation of each step (in, "
              "on, at the target, open, closed).")


def _feedback(text: str) -> str:
    return f"\nYour previous reply was refused: {text}. Correct it." if text else ""


def _demo_text(r: PlanRequest) -> str:
    if r.library is None:
        return "(no library given: leave demo_ids empty)"
    lines = []
    for skill, demos in r.library.by_skill.items():
        items = ", ".join(f"{d.id}" + (f" ({d.text})" if d.text else "") for d in demos) or "(none)"
        lines.append(f"- {skill}: {items}")
    return "\n".join(lines)
