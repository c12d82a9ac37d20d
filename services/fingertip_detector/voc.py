"""Pascal VOC annotations exactly as labelImg writes them (the thesis's format).

One XML file per image: ``folder``, ``filename``, ``path``, ``source/database``, ``size``
(width, height, depth), ``segmented``, and one ``object`` per box (``name``, ``pose``,
``truncated``, ``difficult``, ``bndbox`` with integer ``xmin ymin xmax ymax``, 1-based as
labelImg saves them). Labs can drop their own annotated photos next to the simulated ones.
"""

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Box:
    name: str  # "thumb" or "finger"
    xmin: int
    ymin: int
    xmax: int
    ymax: int
    difficult: bool = False
    truncated: bool = False


@dataclass
class Annotation:
    filename: str
    width: int
    height: int
    depth: int = 3
    folder: str = "images"
    path: str = ""
    boxes: list[Box] = field(default_factory=list)


def _text(parent: ET.Element, tag: str, value: object) -> ET.Element:
    element = ET.SubElement(parent, tag)
    element.text = str(value)
    return element


def write(annotation: Annotation, path: Path) -> None:
    root = ET.Element("annotation")
    _text(root, "folder", annotation.folder)
    _text(root, "filename", annotation.filename)
    _text(root, "path", annotation.path or annotation.filename)
    source = ET.SubElement(root, "source")
    _text(source, "database", "Unknown")
    size = ET.SubElement(root, "size")
    _text(size, "width", annotation.width)
    _text(size, "height", annotation.height)
    _text(size, "depth", annotation.depth)
    _text(root, "segmented", 0)
    for box in annotation.boxes:
        element = ET.SubElement(root, "object")
        _text(element, "name", box.name)
        _text(element, "pose", "Unspecified")
        _text(element, "truncated", int(box.truncated))
        _text(element, "difficult", int(box.difficult))
        bndbox = ET.SubElement(element, "bndbox")
        for tag in ("xmin", "ymin", "xmax", "ymax"):
            _text(bndbox, tag, getattr(box, tag))
    ET.indent(root, space="\t")
    path.write_text(ET.tostring(root, encoding="unicode") + "\n", encoding="utf-8")


def read(path: Path) -> Annotation:
    """An annotation in labelImg's layout; fails clearly on a file that is not one."""
    root = ET.parse(path).getroot()
    if root.tag != "annotation":
        raise ValueError(f"{path}: not a Pascal VOC annotation (root <{root.tag}>)")

    def number(element: ET.Element | None, tag: str) -> int:
        found = element.find(tag) if element is not None else None
        if found is None or found.text is None:
            raise ValueError(f"{path}: missing <{tag}>")
        return int(float(found.text))  # some tools write 12.0

    size = root.find("size")
    boxes = []
    for element in root.iter("object"):
        bndbox = element.find("bndbox")
        name = element.findtext("name")
        if not name:
            raise ValueError(f"{path}: an object without a <name>")
        boxes.append(
            Box(
                name,
                number(bndbox, "xmin"),
                number(bndbox, "ymin"),
                number(bndbox, "xmax"),
                number(bndbox, "ymax"),
                difficult=element.findtext("difficult", "0") == "1",
                truncated=element.findtext("truncated", "0") == "1",
            )
        )
    return Annotation(
        filename=root.findtext("filename", ""),
        width=number(size, "width"),
        height=number(size, "height"),
        depth=number(size, "depth"),
        folder=root.findtext("folder", ""),
        path=root.findtext("path", ""),
        boxes=boxes,
    )
