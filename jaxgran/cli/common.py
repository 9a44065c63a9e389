"""What every command shares: the parser that fails in one line, common options, progress,
reading a packing file, and the one-line form of jaxgran's own errors."""

from __future__ import annotations

import argparse

from ..errors import ContactLawError, JaxgranError, OptionError
from ..io import load_any
from ..law import LinearContactLaw
from ..progress import terminal_progress


class Parser(argparse.ArgumentParser):
    """A bad option is one line too (and exit status 2), like every other jaxgran error."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def add_figure_options(p: argparse.ArgumentParser) -> None:
    """``--format``, ``--dpi`` and ``--units`` for a command that writes figures."""
    from ..plot import FIGURE_FORMATS  # matplotlib: imported once MPLBACKEND is set

    g = p.add_argument_group("figures")
    g.add_argument("--format", default="png", choices=FIGURE_FORMATS, help="figure format")
    g.add_argument("--dpi", type=int, default=150, help="figure resolution (default 150)")
    g.add_argument(
        "--units",
        default="in,lb,lb-in",
        help="unit names for the axis labels: LENGTH,FORCE[,MOMENT] (default in,lb,lb-in)",
    )


def add_quiet_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress (shown only on a terminal)")


def seed_type(text: str) -> int:
    """argparse type of a ``--seed``: an integer >= 0."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"a seed is an integer >= 0, got {text!r}")
    return v


def progress(args: argparse.Namespace) -> bool:
    """progress= for the library: a bar on a terminal, nothing on a pipe or with --quiet."""
    return terminal_progress(getattr(args, "quiet", False))


def load_packing(path):
    """A packing file of any format jaxgran reads (:func:`jaxgran.io.load_any`)."""
    return load_any(path)


def error_line(command: str, exc: JaxgranError) -> str:
    """``jaxgran COMMAND: error: ...``; the library's advice names its argument, on the
    command line it is the flag."""
    msg = str(exc).replace("pass overwrite=True", "pass --overwrite")
    return f"jaxgran {command}: error: {msg}"


# --------------------------------------------------------------------------- DEM files

LAWS = ("linear", "file", "hertz-mindlin", "yade-linear", "rolling-resistance")


def add_dem_options(p: argparse.ArgumentParser) -> None:
    """The options of a command that reads a DEM state (:func:`jaxgran.io.read_dem`)."""
    g = p.add_argument_group("DEM files (LAMMPS/LIGGGHTS, YADE, MercuryDPM)")
    g.add_argument("--frame", type=int, help="the frame to read (default: the last)")
    g.add_argument("--timestep", type=int, help="LAMMPS dump: the frame of this timestep")
    g.add_argument("--radius", type=float, help="LAMMPS dump without a radius column: radius")
    g.add_argument(
        "--gap-tolerance",
        type=float,
        default=0.0,
        help="detected contacts: pairs whose gap is at most this (default 0: overlaps)",
    )
    g.add_argument(
        "--contact-point",
        choices=("gap_middle", "center_line"),
        default="gap_middle",
        help="where detected contacts' points lie (default: the middle of the overlap)",
    )
    g.add_argument(
        "--contacts",
        metavar="FILE",
        help="contacts, forces and stiffnesses written by the DEM code (LAMMPS local dump, "
        "YADE contact export, MercuryDPM .fstat): used as given",
    )
    g.add_argument(
        "--contact-columns",
        metavar="NAMES",
        help="names of a local dump's c_ID[k] columns, or the pair/gran/local keywords "
        "(e.g. 'pos id force delta contactPoint')",
    )
    g.add_argument(
        "--periodic",
        choices=("auto", "yes", "no"),
        default="auto",
        help="periodic packing: auto (when the box is periodic in every axis), yes, no",
    )


def add_law_options(p: argparse.ArgumentParser, *, springs: bool = True) -> None:
    """``--law`` and its parameters (:func:`build_law`); ``springs=False`` for a command
    that already has ``--kn --ks --G``."""
    g = p.add_argument_group("contact law")
    g.add_argument(
        "--law",
        choices=LAWS,
        help="linear (--kn --ks --G), file (the stiffnesses of --contacts), hertz-mindlin "
        "(--E --nu), yade-linear (--E --nu: YADE's young and poisson), rolling-resistance "
        "(--E --nu --mu-r; LIGGGHTS epsd/epsd2). Default: file when --contacts carries "
        "kn and ks, else linear",
    )
    if springs:
        g.add_argument("--kn", type=float, default=1.0, help="linear: normal spring")
        g.add_argument("--ks", type=float, default=0.5, help="linear: tangential spring")
        g.add_argument("--G", type=float, default=0.1, help="linear: rotation spring")
    g.add_argument("--E", type=float, help="Young's modulus (hertz-mindlin, yade-linear, ...)")
    g.add_argument("--nu", type=float, help="Poisson's ratio (YADE: its ks/kn 'poisson')")
    g.add_argument("--mu-r", type=float, default=0.0, help="rolling-resistance: mu_r")
    g.add_argument(
        "--law-param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a further keyword of the law's from_materials (repeatable)",
    )


def read_state(args: argparse.Namespace, path=None, dim=None):
    """The DEM state a command's options name (:func:`jaxgran.io.read_dem`; ``dim`` its
    dim=)."""
    from ..io import read_dem

    periodic = {"auto": "auto", "yes": True, "no": False}[getattr(args, "periodic", "auto")]
    return read_dem(
        path if path is not None else args.packing,
        contacts=getattr(args, "contacts", None),
        frame=getattr(args, "frame", None),
        timestep=getattr(args, "timestep", None),
        radius=getattr(args, "radius", None),
        dim=dim,
        gap_tolerance=getattr(args, "gap_tolerance", 0.0),
        contact_point_rule=getattr(args, "contact_point", "gap_middle"),
        periodic=periodic,
        columns=getattr(args, "contact_columns", None),
    )


def _law_params(args) -> dict:
    out = {}
    for item in args.law_param:
        name, sep, value = item.partition("=")
        if not sep or not name.isidentifier():
            raise OptionError(f"--law-param takes NAME=VALUE, got {item!r}")
        try:
            out[name] = float(value)
        except ValueError:
            out[name] = value
    return out


def build_law(args: argparse.Namespace, state):
    """The contact law the options name, for ``state.packing``; h6's laws
    (:mod:`jaxgran.laws`) are imported only when named."""
    name = args.law
    if name is None:
        name = "file" if state.kn is not None and state.ks is not None else "linear"
    if name == "linear":
        return LinearContactLaw(args.kn, args.ks, args.G)
    if name == "file":
        if not state.contacts_from_file:
            raise OptionError("--law file needs --contacts FILE with kn and ks columns")
        return state.law_from_file(G=None)
    if args.E is None or args.nu is None:
        raise OptionError(f"--law {name} needs --E and --nu")
    try:
        from .. import laws
    except ImportError:
        raise OptionError(
            f"--law {name} needs jaxgran.laws, which this installation lacks; accepted here: "
            "linear, file"
        ) from None
    extra = _law_params(args)
    packing = state.packing
    try:
        if name == "hertz-mindlin":
            return laws.HertzMindlin.from_materials(packing, args.E, args.nu, **extra)
        if name == "yade-linear":
            return laws.YadeLinear.from_materials(packing, args.E, args.nu, **extra)
        return laws.RollingResistance.from_materials(packing, args.E, args.nu, args.mu_r, **extra)
    except TypeError as exc:
        raise OptionError(f"--law {name}: {exc}") from None


def as_linear(law, packing) -> LinearContactLaw:
    """``law``'s tangent at the packing's state as a per-contact LinearContactLaw (kn, ks,
    kt, Gn, Gs, Gt in each contact's local frame), for the commands whose core takes the
    linear law; a law whose tangent couples stretch and rotation, or the two tangential
    directions, raises ContactLawError (its [C] is not that of springs)."""
    if isinstance(law, LinearContactLaw):
        return law
    import numpy as np

    from ..law import local_frame
    from ..operators import tangent

    S, _ = tangent(law, packing)
    S = np.asarray(S)
    n = np.asarray(packing.normals)
    s, t = (np.asarray(v) if v is not None else None for v in local_frame(n))
    d = n.shape[1]
    axes = [n, s] if d == 2 else [n, s, t]
    R = np.stack(axes, axis=1)  # (M, d, d): rows n, s, t
    K = np.einsum("mij,mjk,mlk->mil", R, S[:, :d, :d], R)
    if d == 2:
        G = S[:, d:, d:]
    else:
        G = np.einsum("mij,mjk,mlk->mil", R, S[:, d:, d:], R)
    scale = float(np.abs(S).max(initial=0.0))
    off = max(
        float(np.abs(S[:, :d, d:]).max(initial=0.0)),
        float(np.abs(K - K * np.eye(d)).max(initial=0.0)),
        float(np.abs(G - G * np.eye(G.shape[1])).max(initial=0.0)),
    )
    if off > 1e-10 * max(scale, np.finfo(float).tiny):
        raise ContactLawError(
            f"{type(law).__name__}'s tangent couples directions (off-diagonal {off:.3g} of "
            f"{scale:.3g}); this command takes spring laws"
        )
    kn, ks = K[:, 0, 0], K[:, 1, 1]
    if d == 2:
        return LinearContactLaw(kn, ks, G[:, 0, 0], allow_negative=True)
    return LinearContactLaw(
        kn, ks, kt=K[:, 2, 2], Gn=G[:, 0, 0], Gs=G[:, 1, 1], Gt=G[:, 2, 2], allow_negative=True
    )


def source_line(source: dict) -> str:
    """``LAMMPS dump: frame 1 (timestep 500); box periodic in x, z (boundary pp ff pp)``."""
    where = source["format"]
    if source.get("frame") is not None and source.get("timestep") is not None:
        where += f": frame {source['frame']} (timestep {source['timestep']})"
    elif source.get("time") is not None:
        where += f": frame {source['frame']} (time {source['time']:g})"
    elif source.get("frame") is not None:
        where += f": frame {source['frame']}"
    axes = source.get("periodic_axes") or []
    box = f"box periodic in {', '.join(axes)}" if axes else "box not periodic"
    if source.get("boundary"):
        box += f" (boundary {' '.join(source['boundary'])})"
    if source.get("periodic"):
        box += "; a periodic packing"
    if source.get("contacts"):
        box += f"; contacts from {source['contacts']}"
    return f"{where}; {box}"
