"""Editing start tags of an MJCF string in place: the rest of the text, asset paths included,
stays byte for byte (a twin's ``model_file`` differs from the source's only where the mirror
moved something).

Tags are found by a small tokenizer (comments skipped, quoted attribute values may hold ``>``)
instead of a parse and re-serialisation, which would rewrite every number and attribute order.
"""
from __future__ import annotations

import re

import numpy as np

from mirrorgen.errors import MirrorgenError

__all__ = ["TAG", "ORIENT_ATTRS", "fmt", "has_attr", "get_attr", "move_body", "set_attr", "set_body_pose",
           "vector_attr"]

#: a body's orientation attributes (MJCF allows one of them)
ORIENT_ATTRS = ("quat", "euler", "axisangle", "xyaxes", "zaxis")
#: one comment, start tag or end tag: groups (closing "/", tag name, attributes, self-closing "/")
TAG = re.compile(r'<!--.*?-->|<(/?)([A-Za-z_][\w.:-]*)((?:[^>"\']|"[^"]*"|\'[^\']*\')*?)(/?)>', re.S)


def fmt(v) -> str:
    """Numbers as MJCF writes them (12 significant digits, tiny values as 0)."""
    return " ".join(f"{float(c):.12g}" if abs(float(c)) > 1e-15 else "0" for c in np.ravel(v))


def has_attr(tag: str, name: str) -> bool:
    return re.search(r'\s' + re.escape(name) + r'\s*=', tag) is not None


def get_attr(tag: str, name: str) -> str | None:
    """The value of attribute ``name`` in start tag text ``tag``, or None."""
    mt = re.search(r'\s' + re.escape(name) + r'\s*=\s*("([^"]*)"|\'([^\']*)\')', tag)
    if mt is None:
        return None
    return mt.group(2) if mt.group(2) is not None else mt.group(3)


def vector_attr(tag: str, name: str, default) -> np.ndarray:
    """A numeric attribute as a float array, ``default`` when absent."""
    v = get_attr(tag, name)
    return np.array(default if v is None else v.split(), dtype=np.float64)


def set_attr(tag: str, name: str, value: str | None) -> str:
    """Set (or with ``value=None`` remove) attribute ``name`` in the start tag text ``tag``."""
    pat = re.compile(r'(\s)' + re.escape(name) + r'\s*=\s*("[^"]*"|\'[^\']*\')')
    if value is None:
        return pat.sub("", tag)
    if pat.search(tag):
        return pat.sub(lambda mt: f'{mt.group(1)}{name}="{value}"', tag, count=1)
    end = len(tag) - (2 if tag.endswith("/>") else 1)
    return tag[:end].rstrip() + f' {name}="{value}"' + tag[end:]


def set_body_pose(xml: str, name: str, pos: np.ndarray, quat: np.ndarray) -> str:
    """``xml`` with body ``name``'s start tag at ``pos``, ``quat`` (wxyz; the sign with w >= 0)."""
    pattern = re.compile(r'<body\b[^>]*?\sname\s*=\s*(["\'])' + re.escape(name) + r'\1[^>]*>')
    hits = list(pattern.finditer(xml))
    if len(hits) != 1:
        raise MirrorgenError(f"found {len(hits)} <body name={name!r}> tags in the XML, expected one",
                             key="model_file")
    if quat[0] < 0 or (quat[0] == 0 and quat[np.flatnonzero(quat)[0]] < 0):
        quat = -quat  # a static pose: pick the sign with w >= 0
    tag = hits[0].group(0)
    had_orientation = any(has_attr(tag, a) for a in ORIENT_ATTRS)
    new = tag
    for a in ORIENT_ATTRS[1:]:
        new = set_attr(new, a, None)
    new = set_attr(new, "pos", fmt(pos))
    if had_orientation or not np.allclose(quat, [1, 0, 0, 0], atol=1e-12):
        new = set_attr(new, "quat", fmt(quat))
    return xml[:hits[0].start()] + new + xml[hits[0].end():]


def _body_span(xml: str, name: str) -> tuple[int, int, int]:
    """(start, end of the start tag, end) of body ``name``'s element in ``xml``."""
    depth, start, tag_end = 0, None, None
    for mt in TAG.finditer(xml):
        closing, tag, attrs, empty = mt.group(1), mt.group(2), mt.group(3), mt.group(4)
        if tag != "body":
            continue
        if start is None:
            if not closing and get_attr(f"<body{attrs or ''}>", "name") == name:
                if empty:
                    return mt.start(), mt.end(), mt.end()
                start, tag_end, depth = mt.start(), mt.end(), 1
            continue
        if closing:
            depth -= 1
            if depth == 0:
                return start, tag_end, mt.end()
        elif not empty:
            depth += 1
    raise MirrorgenError(f"model_file has no <body name={name!r}> element", key="model_file")


def move_body(xml: str, name: str, parent: str) -> str:
    """``xml`` with body ``name``'s whole element (its children included) moved from where it is to
    the first child of body ``parent``; its own pose attributes unchanged (they are now relative to
    ``parent``: :func:`set_body_pose` them). The rest of the text stays byte for byte."""
    start, _, end = _body_span(xml, name)
    element = xml[start:end]
    rest = xml[:start] + xml[end:]
    _, into, _ = _body_span(rest, parent)
    return rest[:into] + element + rest[into:]
