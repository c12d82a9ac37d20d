"""The objects the robot hands over (LAB.md §7): their shapes, sizes and masses.

Shared by the simulated world (which builds and weighs them), the gripper (which says on
``gripper/state`` what it holds) and the fingertip detector (whose grasp rule takes the
object's front and back planes and its two sides from here). Each object is held the way
the SDH holds the bottle: upright in the handover pose, its centre at the grasp's centre on
the tool axis, the fingers closing across its ``width`` (tool x), its ``depth`` along the
tool axis (toward the receiver), its ``height`` vertical.

A book stands upright with its thin side between the fingers and is held out edge first,
as a person hands one over; a mug's handle points toward the robot. An object deeper than
the bottle sits further out than the grasp's centre, so that its near face clears what
would otherwise run into it, and one shorter than it is held by its lower part, so that the
receiver's fingers find its upper part above the SDH's (:func:`centre_tool`).
"""

from dataclasses import dataclass

from common import gen3

SHAPES = ("cylinder", "box")


@dataclass(frozen=True)
class HeldObject:
    name: str
    shape: str  # "cylinder" (width = depth = the diameter) or "box"
    width: float  # across the fingers (tool x), m
    depth: float  # along the tool axis, toward the receiver, m
    height: float  # m
    mass: float  # kg, nominal
    handle: bool = False  # a mug's: visible, never grasped
    grasps: tuple[str, ...] = ("power", "pinch")  # a book is too thin to wrap: pinch only

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"{self.name}: shape {self.shape!r} must be one of {SHAPES}")
        if min(self.width, self.depth, self.height, self.mass) <= 0:
            raise ValueError(f"{self.name}: sizes and mass must be positive")
        if self.shape == "cylinder" and self.width != self.depth:
            raise ValueError(f"{self.name}: a cylinder's width and depth are its diameter")

    @property
    def half_width(self) -> float:
        return self.width / 2

    @property
    def half_depth(self) -> float:
        return self.depth / 2

    def inertia_diagonal(self, mass: float | None = None) -> tuple[float, float, float]:
        """About its centre, in its own frame (x across, y along the tool axis, z up)."""
        m = self.mass if mass is None else mass
        w, d, h = self.width, self.depth, self.height
        if self.shape == "cylinder":
            r = w / 2
            lateral = m * (3 * r * r + h * h) / 12
            return lateral, lateral, m * r * r / 2
        return m * (d * d + h * h) / 12, m * (w * w + h * h) / 12, m * (w * w + d * d) / 12


# LAB.md §3's bottle, and LAB.md §7's others at everyday sizes and masses.
CATALOGUE: dict[str, HeldObject] = {
    o.name: o
    for o in (
        HeldObject("bottle", "cylinder", 0.065, 0.065, 0.200, 0.50),
        HeldObject("can", "cylinder", 0.066, 0.066, 0.122, 0.37),
        HeldObject("mug", "cylinder", 0.082, 0.082, 0.096, 0.35, handle=True),
        HeldObject("box", "box", 0.070, 0.060, 0.180, 0.40),
        HeldObject("book", "box", 0.024, 0.150, 0.230, 0.55, grasps=("pinch",)),
    )
}
DEFAULT_OBJECT = "bottle"


def held_object(name: str) -> HeldObject:
    """The catalogue's object called ``name``; an unknown name fails clearly."""
    try:
        return CATALOGUE[name]
    except KeyError:
        raise ValueError(f"object {name!r} must be one of {', '.join(CATALOGUE)}") from None


# How far out along the tool axis (m) a held object's near face must be: clear of the
# fingers' bases in the power grasp, beyond the proximal pads in the pinch (whose
# controller presses the distal pads only).
NEAR_FACE_CLEARANCE = {"power": 0.10, "pinch": 0.175}
# An object's top is at least this far above the tool axis (m): the SDH's fingers cover the
# band within 35 mm of it, and the receiver's need room above them.
TOP_ABOVE_AXIS = 0.065


def centre_tool(held: HeldObject, grasp: str) -> tuple[float, float, float]:
    """Where ``held``'s centre is in the tool frame when ``grasp`` holds it (tool y up):
    the grasp's centre, further out when the object is too deep for it, higher when it is
    too short."""
    if grasp not in gen3.GRASP_CENTRES_TOOL:
        raise ValueError(f"grasp {grasp!r} must be one of {sorted(gen3.GRASP_CENTRES_TOOL)}")
    x, y, z = gen3.GRASP_CENTRES_TOOL[grasp]
    up = max(0.0, TOP_ABOVE_AXIS - held.height / 2)
    return x, y + up, max(z, NEAR_FACE_CLEARANCE[grasp] + held.half_depth)
