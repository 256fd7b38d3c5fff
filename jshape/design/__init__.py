"""The design wing (layer 4): shapers and commands found by optimisation.

Submodules (one concept each):

* :mod:`jshape.design.constraints` -- composable residual functions;
* :mod:`jshape.design.solver` -- the generic jitted solver and its results;
* :mod:`jshape.design.recipes` -- named families (``solve``, ``solve_batch``);
* :mod:`jshape.design.fits` -- least-squares curve fits over zeta (``fit_curves``);
* :mod:`jshape.design.fronts` -- insensitivity-duration fronts with certified bounds;
* :mod:`jshape.design.command_opt` -- segment layouts of smooth commands.

Names are imported lazily so that importing :mod:`jshape` stays fast.
"""
import importlib

_EXPORTS = {
    # constraints / solver / recipes / fits
    "solve": "recipes",
    "solve_batch": "recipes",
    "FAMILIES": "recipes",
    "NoSolutionError": "recipes",
    "DesignWarning": "recipes",
    "Problem": "solver",
    "SolveResult": "solver",
    "solve_problem": "solver",
    "fit_curves": "fits",
    "CurveFit": "fits",
    "constraint_set": "recipes",
    # fronts
    "pareto_front": "fronts",
    "Front": "fronts",
    # smooth commands
    "optimize_command": "command_opt",
    "optimize_commands": "command_opt",
    "shortest_command": "command_opt",
    "CommandResult": "command_opt",
}


def __getattr__(name):
    if name in _EXPORTS:
        module = importlib.import_module(f".{_EXPORTS[name]}", __name__)
        return getattr(module, name)
    if name in ("constraints", "solver", "recipes", "fits", "fronts", "command_opt"):
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'jshape.design' has no attribute {name!r}")


def __dir__():
    return sorted(list(_EXPORTS) + ["constraints", "solver", "recipes", "fits", "fronts", "command_opt"])
