"""An XML file read with the standard library's ElementTree, with errors that name the file
and the missing element (the vendor metadata readers, scenarios.readers, and the RPC
readers, scenarios.rpc)."""

import xml.etree.ElementTree as ET

import numpy as np

from .inputs import open_input


class XmlDoc:
    """An XML file; element paths are ElementTree paths relative to the root."""

    def __init__(self, path, root_tag=None):
        self.path = str(path)
        try:
            with open_input(self.path, "rb") as f:
                self.root = ET.parse(f).getroot()
        except ET.ParseError as e:
            raise ValueError(f"{self.path}: malformed XML ({e})") from None
        except OSError as e:
            raise ValueError(f"{self.path}: cannot read ({e})") from None
        if root_tag is not None and self.root.tag != root_tag:
            raise ValueError(f"{self.path}: root element is <{self.root.tag}>, expected <{root_tag}>")

    def find(self, path, node=None):
        el = (self.root if node is None else node).find(path)
        if el is None:
            where = "" if node is None else f" under <{node.tag}>"
            raise ValueError(f"{self.path}: missing element {path}{where}")
        return el

    def findall(self, path, node=None, at_least=1):
        els = (self.root if node is None else node).findall(path)
        if len(els) < at_least:
            where = "" if node is None else f" under <{node.tag}>"
            raise ValueError(f"{self.path}: need at least {at_least} element(s) {path}{where}, found {len(els)}")
        return els

    def text(self, path, node=None):
        el = self.find(path, node)
        if el.text is None or not el.text.strip():
            raise ValueError(f"{self.path}: element {path} is empty")
        return el.text.strip()

    def float(self, path, node=None):
        s = self.text(path, node)
        try:
            v = float(s)
        except ValueError:
            raise ValueError(f"{self.path}: element {path} is not a number: {s!r}") from None
        self._finite(path, np.array([v]))
        return v

    def floats(self, path, node=None, n=None):
        s = self.text(path, node)
        try:
            v = np.array([float(x) for x in s.split()])
        except ValueError:
            raise ValueError(f"{self.path}: element {path} is not a list of numbers: {s[:60]!r}") from None
        if n is not None and v.size != n:
            raise ValueError(f"{self.path}: element {path} has {v.size} numbers, expected {n}")
        self._finite(path, v)
        return v

    def _finite(self, path, v):
        """ValueError naming the element unless every number of `v` is finite (a NaN of the
        metadata would otherwise surface as a projection that fails far from its cause)."""
        if not np.all(np.isfinite(v)):
            bad = v[~np.isfinite(v)][0]
            raise ValueError(f"{self.path}: element {path} holds {'NaN' if np.isnan(bad) else bad} (every number of the metadata must be finite)")

    def int(self, path, node=None):
        v = self.float(path, node)
        if v != round(v):
            raise ValueError(f"{self.path}: element {path} is not an integer: {v}")
        return int(round(v))
