"""Prompt templates: `planner/prompts/<name>.txt`, packaged with radar_mjx.planner.

A template file has a `## system` section (optional) and a `## user` section; fields are
`${name}` placeholders (string.Template, so JSON braces need no escaping). `load_prompt(name)`
reads one (cached); `Prompt.render(**fields)` fills both sections and names any missing field.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import string

PROMPTS = ("grounding", "propose", "plan", "question", "answer", "decode")


@dataclasses.dataclass(frozen=True)
class Prompt:
    """A loaded template: its name and the raw system and user sections."""

    name: str
    system: str
    user: str

    def render(self, **fields: str) -> tuple[str, str]:
        """(system, user) with every ${field} filled; ValueError names a missing field."""
        try:
            return (string.Template(self.system).substitute(fields).strip(),
                    string.Template(self.user).substitute(fields).strip())
        except KeyError as e:
            raise ValueError(f"prompt {self.name!r} needs field {e.args[0]!r}; got {sorted(fields)}") from None


def _sections(name: str, text: str) -> dict[str, str]:
    out: dict[str, list[str]] = {}
    cur = None
    for line in text.splitlines():
        if line.startswith("## ") and line[3:].strip() in ("system", "user"):
            cur = line[3:].strip()
            out[cur] = []
        elif cur is not None:
            out[cur].append(line)
        elif line.strip():
            raise ValueError(f"prompt {name!r}: text before the first '## system' or '## user' line")
    if "user" not in out:
        raise ValueError(f"prompt {name!r} has no '## user' section")
    return {k: "\n".join(v).strip() for k, v in out.items()}


@functools.lru_cache(maxsize=None)
def load_prompt(name: str) -> Prompt:
    """The template `name` (one of PROMPTS)."""
    if name not in PROMPTS:
        raise ValueError(f"unknown prompt {name!r}; known: {', '.join(PROMPTS)}")
    text = (importlib.resources.files("radar_mjx.planner") / "prompts" / f"{name}.txt").read_text()
    s = _sections(name, text)
    return Prompt(name, s.get("system", ""), s["user"])
