"""The input files of a study of the user's plant, written into the study's folder before it runs.

* **The plant** (:func:`write_plant_files`): the plant file's module, converter and load files
  (after the ``--module/--converter/--load`` overrides) copied into ``DIR/plant/`` with a plant
  file naming them by path, so every design script of the study reads the same plant, and a
  study folder keeps what it was made for even if the user's files change later.
* **The dataset plan** (:func:`plan_for_plant`): a plan's scenario ranges are absolute numbers
  (irradiance in W/m2, references in V, load factors) written for the plant it names, so the plan
  format cannot follow another plant by itself.  The study therefore generates its plan from the
  shipped one (``default``, or ``smoke`` for a fast study): every irradiance, reference and
  load-factor value is mapped affinely from the shipped plan's plant envelope onto the study plant's
  (reference steps scaled by the ratio of the reference spans), the counts, durations, seed,
  split and optimal-control settings kept, and ``plant`` set to the study's plant file.  For a plant
  with the default envelope (another converter, say) the ranges come out unchanged.
* **The PID specification** (:func:`spec_for_plant`): the same mapping of its design and
  validation grids (``irradiance_W_m2``, ``v_ref_V``, ``load_factor``); a fast study uses the
  toy grid of the fast pipeline (2 x 2 points, one derivative filter, one refinement).
"""

from __future__ import annotations

import shutil
from pathlib import Path

from ..core.io import atomic_write_text
from ..core.paths import designs_dir
from ..core.tomlwrite import dumps
from ..model.files import find_model_file, read_toml
from ..model.plant import LoadParams, Plant, load_plant

__all__ = ["write_plant_files", "plan_for_plant", "spec_for_plant", "FAST_SPEC_GRID"]

#: The fast study's PID grid, on the default envelope (mapped onto the plant's like the rest):
#: the toy grid of the fast pipeline's test specification (``tests/data/pid_spec_fast.toml``).
FAST_SPEC_GRID = {"irradiance_W_m2": [600.0, 1000.0], "v_ref_V": [200.0, 250.0], "load_factor": [1.0]}
#: Digits the mapped values are rounded to (0.1 V, 1 W/m2 are what the plans use; 1e-6 keeps an
#: unchanged envelope exactly unchanged).
_DIGITS = 6


def _component_files(plant_name: str, module: str | None, converter: str | None, load: str | None) -> dict:
    """The module, converter and load files a plant file names, after the overrides."""
    table = read_toml(find_model_file("plants", plant_name))["plant"]
    return {"pv_modules": find_model_file("pv_modules", module or table["pv_module"]),
            "converters": find_model_file("converters", converter or table["converter"]),
            "loads": find_model_file("loads", load or table["load"]),
            "devices": table.get("devices", "ideal")}


def write_plant_files(folder: Path, plant_name: str, module: str | None = None, converter: str | None = None,
                      load: str | None = None) -> Path:
    """Copy the plant's files into ``folder`` and write a plant file naming them by path.

    Parameters
    ----------
    folder : Path
        ``DIR/plant`` of the study (created).
    plant_name : str
        Plant file name or path.
    module, converter, load : str, optional
        Overrides, as :func:`workbench.model.plant.load_plant` takes them.

    Returns
    -------
    Path
        ``folder/<plant file stem>.toml``; :func:`load_plant` of it gives the same plant (the same
        fingerprint) as ``load_plant(plant_name, pv_module=module, converter=converter, load=load)``.
    """
    files = _component_files(plant_name, module, converter, load)
    folder = Path(folder).resolve()
    names = {}
    for kind, key in (("pv_modules", "pv_module"), ("converters", "converter"), ("loads", "load")):
        src = files[kind]
        dst = folder / kind / f"{src.stem}.toml"
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        names[key] = str(dst)
    doc = {"plant": {**names, "devices": files["devices"]}}
    path = folder / f"{find_model_file('plants', plant_name).stem}.toml"
    atomic_write_text(path, dumps(doc, header=f"The plant of this study (written by workbench study from {plant_name})."))
    return path


def _affine(lo0: float, hi0: float, lo1: float, hi1: float):
    def f(x):
        if hi0 == lo0:
            return round(float(lo1), _DIGITS)
        return round(lo1 + (float(x) - lo0) * (hi1 - lo1) / (hi0 - lo0), _DIGITS)
    return f


def _mappers(base: LoadParams, new: LoadParams) -> dict:
    g = _affine(base.irradiance_min, base.irradiance_max, new.irradiance_min, new.irradiance_max)
    v = _affine(base.v_ref_min, base.v_ref_max, new.v_ref_min, new.v_ref_max)
    span0, span1 = base.v_ref_max - base.v_ref_min, new.v_ref_max - new.v_ref_min
    dv = (lambda x: round(float(x) * span1 / span0, _DIGITS)) if span0 > 0 else (lambda x: 0.0)
    lf = _affine(base.load_factor_min, base.load_factor_max, new.load_factor_min, new.load_factor_max)
    return {"irradiance": g, "irradiance_from": g, "irradiance_to": g, "irradiance_W_m2": g,
            "v_ref": v, "v_ref_from": v, "v_ref_V": v, "v_ref_delta": dv,
            "load_factor": lf, "load_factor_from": lf, "load_factor_to": lf}


def _mapped(value, f):
    if isinstance(value, list):
        return [f(e) for e in value]
    return f(value)


def _map_table(table: dict, maps: dict) -> dict:
    return {k: (_mapped(v, maps[k]) if k in maps else v) for k, v in table.items()}


def plan_for_plant(base_plan: str, plant_file: Path, plant: Plant, out: Path) -> Path:
    """Write the dataset plan ``base_plan`` mapped onto ``plant``'s envelope (see the module docstring).

    Parameters
    ----------
    base_plan : str
        A shipped plan's name (``default``, ``smoke``) or a plan file.
    plant_file : Path
        The study's plant file (what the plan's ``plant`` names).
    plant : Plant
        The plant it loads.
    out : Path
        The plan file to write.

    Returns
    -------
    Path
        ``out``.
    """
    from ..dataset.plan import find_plan

    raw = read_toml(find_plan(base_plan))
    maps = _mappers(load_plant(raw["plan"]["plant"]).load, plant.load)
    doc = {}
    for k, v in raw.items():
        if k == "groups":
            doc[k] = [_map_table(g, maps) for g in v]
        elif k == "plan":
            doc[k] = {**v, "plant": str(plant_file)}
        elif k == "meta":
            doc[k] = {**v, "name": f"{v.get('name', base_plan)}-{Path(plant_file).stem}",
                      "description": f"{v.get('description', '')} (mapped onto the envelope of {plant.load.name})"}
        else:
            doc[k] = v
    atomic_write_text(out, dumps(doc, header=f"Plan '{base_plan}' mapped onto this study's plant envelope "
                                             "(workbench/report/study_inputs.py)."))
    return Path(out)


def spec_for_plant(plant: Plant, out: Path, *, fast: bool = False, base: Path | None = None) -> Path:
    """Write the PID specification with its grids mapped onto ``plant``'s envelope.

    Parameters
    ----------
    plant : Plant
    out : Path
        The specification file to write.
    fast : bool
        The fast study's toy grid (:data:`FAST_SPEC_GRID`, one derivative filter, one refinement).
    base : Path, optional
        Specification to start from (default the shipped ``pid_spec.toml``, written for the default
        plant's envelope).

    Returns
    -------
    Path
        ``out``.
    """
    raw = read_toml(Path(base) if base else designs_dir() / "pid_spec.toml")
    if fast:
        raw = dict(raw)
        raw["envelope"] = {**raw.get("envelope", {}), **FAST_SPEC_GRID}
        raw["validation"] = {**raw.get("validation", {}), **FAST_SPEC_GRID, "max_refinements": 1}
        raw["controller"] = {**raw.get("controller", {}), "derivative_filter_samples": [1.0]}
    maps = _mappers(load_plant("default").load, plant.load)
    doc = {k: (_map_table(v, maps) if k in ("envelope", "validation") else v) for k, v in raw.items()}
    atomic_write_text(out, dumps(doc, header="The PID specification with its grids mapped onto this study's plant "
                                             "envelope (workbench/report/study_inputs.py)."))
    return Path(out)
