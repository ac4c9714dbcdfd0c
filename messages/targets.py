"""Calibration targets: what is printed and built, which the simulator renders and the solvers detect.

* :class:`Board`: a ChArUco board (a chessboard whose white squares hold
  ArUco markers, OpenCV's ``cv2.aruco.CharucoBoard``). Board frame (OpenCV's):
  origin at the top-left outer corner, x along the columns, y down the rows,
  z into the board; the board lies in z = 0, metres.
* The **origin view** defines the rig's world frame (:mod:`messages.geometry`):
  the board stands at the subject position facing the front camera, so that
  its centre is the world origin, its x axis world x, its y axis world -y
  (up), its z axis world -z (towards the camera): :meth:`Board.world_from_board`.
* :class:`Fixture`: a board with spheres mounted at known board coordinates:
  chrome balls (mirror: light directions, positions, polarizer leaks) and a
  white diffuse ball (LED gains and colour, diffuse leak). Finding the board
  in a photograph places every ball in the world.

A target file (``lightstage-target/1``) overrides the embedded defaults::

    format: lightstage-target/1
    board: {squares: [10, 7], square_m: 0.035, marker_m: 0.026, dictionary: DICT_5X5_100}
    spheres:
      - {kind: chrome, center: [0.07, 0.2, -0.06], radius: 0.038}
      - {kind: chrome, center: [0.28, 0.2, -0.06], radius: 0.038}
      - {kind: diffuse, center: [0.175, 0.205, -0.07], radius: 0.03, albedo: 0.8}
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .document import DocumentError, load

FORMAT = "lightstage-target/1"
DICTIONARIES = ("DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_50", "DICT_5X5_100", "DICT_5X5_250", "DICT_6X6_250")
SPHERE_KINDS = ("chrome", "diffuse")


class TargetError(ValueError):
    """A target description that cannot be used."""


@dataclass(frozen=True)
class Board:
    squares: tuple[int, int] = (10, 7)  # (columns, rows)
    square_m: float = 0.035
    marker_m: float = 0.026
    dictionary: str = "DICT_5X5_100"

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares[0] * self.square_m, self.squares[1] * self.square_m

    @property
    def corners(self) -> np.ndarray:
        """(n, 3) board coordinates of the ChArUco corners (interior chessboard corners), in id order."""
        cols, rows = self.squares
        j, i = np.mgrid[1:rows, 1:cols]
        return np.stack([i.ravel() * self.square_m, j.ravel() * self.square_m, np.zeros(i.size)], axis=1)

    def world_from_board(self) -> np.ndarray:
        """4x4 transform of the origin view (module docstring): board coordinates -> world."""
        w, h = self.size_m
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = T[:3, :3] @ -np.array([w / 2, h / 2, 0.0])
        return T

    def opencv(self):
        """The ``cv2.aruco.CharucoBoard`` (opencv-contrib)."""
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(tuple(self.squares), self.square_m, self.marker_m, d)

    def image(self, pixels_per_m: float) -> np.ndarray:
        """The printed board, uint8, pixel (0, 0) at the board's top-left corner."""
        w, h = self.size_m
        size = (int(round(w * pixels_per_m)), int(round(h * pixels_per_m)))
        return self.opencv().generateImage(size, marginSize=0, borderBits=1)


@dataclass(frozen=True)
class Sphere:
    kind: str  # chrome | diffuse
    center: tuple[float, float, float]  # board coordinates (metres)
    radius: float
    albedo: float = 0.8  # diffuse spheres


@dataclass(frozen=True)
class Fixture:
    board: Board = field(default_factory=Board)
    spheres: tuple[Sphere, ...] = (
        Sphere("chrome", (0.07, 0.19, -0.06), 0.038),
        Sphere("chrome", (0.28, 0.19, -0.06), 0.038),
        Sphere("diffuse", (0.175, 0.195, -0.07), 0.03),
    )

    def of_kind(self, kind: str) -> list[tuple[int, Sphere]]:
        return [(i, s) for i, s in enumerate(self.spheres) if s.kind == kind]

    def centers_in(self, world_from_board: np.ndarray) -> np.ndarray:
        """(n, 3) world centres of the spheres for a board pose."""
        T = np.asarray(world_from_board, dtype=np.float64)
        c = np.array([s.center for s in self.spheres], dtype=np.float64)
        return c @ T[:3, :3].T + T[:3, 3]


def load_target(path: str | Path | None) -> Fixture:
    """The fixture of a target file, or the embedded default (None)."""
    if path is None:
        return Fixture()
    path = Path(path)
    try:
        doc = load(path.read_text(), str(path)).expect("format", "board", "spheres")
    except OSError as exc:
        raise TargetError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except DocumentError as exc:
        raise TargetError(str(exc)) from None
    try:
        if doc.take("format", str) != FORMAT:
            raise TargetError(f"{path}: format must be {FORMAT!r}")
        bd = doc.sub("board", default_empty=True).expect("squares", "square_m", "marker_m", "dictionary")
        d = Board()
        board = Board(tuple(int(x) for x in bd.take("squares", list, length=2, minimum=3, maximum=64,
                                                     default=list(d.squares))),
                      bd.take("square_m", float, above=0.0, default=d.square_m),
                      bd.take("marker_m", float, above=0.0, default=d.marker_m),
                      bd.take("dictionary", str, choices=DICTIONARIES, default=d.dictionary))
        bd.finish()
        if board.marker_m >= board.square_m:
            raise TargetError(f"{path}: board.marker_m must be smaller than board.square_m")
        spheres = []
        if "spheres" in doc:
            for i, node in doc.items_list("spheres"):
                sd = doc.doc_at("spheres", i, node).expect("kind", "center", "radius", "albedo")
                spheres.append(Sphere(sd.take("kind", str, choices=SPHERE_KINDS),
                                      tuple(float(x) for x in sd.take("center", list, length=3, minimum=-10,
                                                                       maximum=10)),
                                      sd.take("radius", float, above=0.0, maximum=1.0),
                                      sd.take("albedo", float, above=0.0, maximum=1.0, default=0.8)))
                sd.finish()
        doc.finish()
    except DocumentError as exc:
        raise TargetError(str(exc)) from None
    return Fixture(board, tuple(spheres) if spheres else Fixture().spheres)
