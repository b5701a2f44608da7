"""Writing the plain-XML input files that SUMO's programs read."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from sammp_ext.io import atomic_path


def write_xml(root: ET.Element, path: Path) -> Path:
    """Write ``root`` indented to ``path`` through a temporary file and a rename."""
    ET.indent(root)
    with atomic_path(path) as tmp:
        ET.ElementTree(root).write(tmp, encoding="UTF-8", xml_declaration=True)
    return path
