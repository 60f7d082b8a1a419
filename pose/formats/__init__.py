"""One writer per robot-job format; each turns a :class:`~pose.jobspec.PreparedJob` into file texts.

Every writer has the signature ``render(job) -> dict[str, str]`` (file name ->
text, in writing order). See docs/job-formats.md for what each file contains.
"""

from __future__ import annotations

from collections.abc import Callable

from pose.formats import csvjob, jbi, jsonjob, krl, ls, rapid, urscript
from pose.jobspec import PreparedJob

WRITERS: dict[str, Callable[[PreparedJob], dict[str, str]]] = {
    "krl": krl.render,
    "rapid": rapid.render,
    "jbi": jbi.render,
    "ls": ls.render,
    "urscript": urscript.render,
    "csv": csvjob.render,
    "json": jsonjob.render,
}

__all__ = ["WRITERS"]
