"""The one page shell of every HTML page the package writes: the results viewer's index and
record pages (leaderboard/viewer/), the leaderboard page (leaderboard/html.py) and the rating
page (judges/annotate.py).

Everything that reaches a page from a results, predictions, verdicts or ratings file is
hostile input: `escape` every string put into markup, `json_script` every data block put
into a `<script type="application/json">` element. Each page carries a Content-Security-Policy
(`csp`): nothing from the network, inline styles, and at most one inline script, allowed by its
SHA-256 (`'none'` for a page without script). `head` writes the document head every page shares:
its doctype, charset, CSP, title and stylesheet (inline, so a page opens from disk).
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
from collections.abc import Sequence


def escape(text: object) -> str:
    """Text safe inside markup and inside a double-quoted attribute."""
    return html.escape(str(text), quote=True)


def json_script(data: object) -> str:
    """JSON safe inside a <script type="application/json"> element (no `</script>` can close it)."""
    text = json.dumps(data, ensure_ascii=False, separators=(",", ":"), allow_nan=False)
    return text.replace("&", "\\u0026").replace("<", "\\u003c").replace(">", "\\u003e")


def script_source(script: str | None) -> str:
    """The CSP source list that allows exactly one inline script (by its SHA-256), or none."""
    if script is None:
        return "'none'"
    digest = base64.b64encode(hashlib.sha256(script.encode("utf-8")).digest()).decode("ascii")
    return f"'sha256-{digest}'"


def csp(script: str | None, img_src: str, connect_src: str | None = None, extra: Sequence[str] = ()) -> str:
    """A page's Content-Security-Policy: nothing by default, images from `img_src`, inline styles,
    `connect_src` when the page talks to its server, the one inline `script` (or none), then the
    `extra` directives."""
    parts = ["default-src 'none'", f"img-src {img_src}", "style-src 'unsafe-inline'"]
    if connect_src is not None:
        parts.append(f"connect-src {connect_src}")
    parts.append(f"script-src {script_source(script)}")
    return "; ".join([*parts, *extra])


def head(title: str, policy: str, style: str, meta: Sequence[tuple[str, str]] = ()) -> str:
    """The document up to `</head>`: doctype, charset, the CSP `policy`, the `meta` (name,
    content) pairs in order, the title and the inline stylesheet."""
    metas = "".join(f'<meta name="{escape(name)}" content="{escape(content)}">' for name, content in meta)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{escape(policy)}">'
        f"{metas}<title>{escape(title)}</title><style>{style}</style></head>"
    )
