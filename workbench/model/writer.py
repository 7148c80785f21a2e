"""Writing a plant as model files: a plant file naming its converter, module and load files.

:func:`write_plant` is the inverse of :func:`workbench.model.plant.load_plant`: every value in SI
units as the shortest decimal that reads back as the same double, so the plant read back has the
same parameters and fingerprint.  The module is written with its five single-diode parameters
(kind ``single_diode``: a datasheet module's fit, or a variant's scaled module, as solved).  A
plant variant (:mod:`workbench.model.tolerances`) is written with its record in the plant file's
``[meta]`` (``nominal_fingerprint``, ``variant_fingerprint``, ``nominal_description``,
``variant_index``, ``tolerances`` and the table ``deviations``), which ``load_plant`` reads back
into :attr:`~workbench.model.plant.Plant.variant_of`: ``workbench verify --plant FILE`` then
runs the nominal plant's designs on it, and refuses them once a value in its files was edited.

Examples
--------
>>> import tempfile
>>> from workbench.model.plant import load_plant
>>> from workbench.model.fingerprint import plant_fingerprint
>>> plant = load_plant("default")
>>> with tempfile.TemporaryDirectory() as folder:
...     back = load_plant(write_plant(plant, folder))
>>> plant_fingerprint(back) == plant_fingerprint(plant)
True
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..core.errors import OutputError, ParameterError
from ..core.validation import PATH, check_args
from .plant import ConverterParams, Plant

__all__ = ["write_plant"]


def _num(x) -> str:
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return str(int(x))
    x = float(x)
    if not math.isfinite(x):
        raise ParameterError(f"cannot write the non-finite value {x} to a model file")
    return repr(x)  # the shortest text that reads back as the same double


def _q(value, unit: str, source: str) -> str:
    return f"{{ value = {_num(value)}, unit = {json.dumps(unit)}, source = {json.dumps(source, ensure_ascii=False)} }}"


def _stem(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]", "_", str(name)).lstrip(".") or "unnamed"


def _converter_text(plant: Plant) -> str:
    from .devices import DEVICE_TABLE_UNITS

    conv = plant.converter
    v = plant.variant_of
    dev = dict(v.deviations) if v is not None else {}

    def src(key):
        mine = [k for k in dev if k == f"converter.{key}" or k.startswith(f"converter.{key}.")]
        if not mine:
            return "as the nominal converter" if v is not None else "written by workbench.model.writer.write_plant"
        return "drawn deviations (a fraction of the nominal value for a relative entry, SI otherwise): " + ", ".join(
            f"{k} {dev[k]:+.6g}" for k in mine)

    lines = [f"# Converter of plant '{plant.name}', written by workbench.model.writer.write_plant (SI units).", "",
             "[meta]", f"name = {json.dumps(conv.name)}",
             f"description = {json.dumps(_description(plant, 'converter'), ensure_ascii=False)}", ""]
    for table, keys in (("components", ("L1", "L2", "L3", "Cin", "C1", "Co", "f_sw")),
                        ("parasitics", ConverterParams._NONNEG), ("limits", ("d_min", "d_max", "v_out_max"))):
        lines.append(f"[{table}]")
        lines += [f"{k} = {_q(getattr(conv, k), ConverterParams._UNITS[k], src(k))}" for k in keys]
        lines.append("")
    if plant.device_table is not None:
        lines.append("[devices]")
        lines += [f"{k} = {_q(x, DEVICE_TABLE_UNITS[k], 'as the nominal converter file')}"
                  for k, x in plant.device_table.items()]
        lines.append("")
    return "\n".join(lines)


def _description(plant: Plant, what: str) -> str:
    v = plant.variant_of
    if v is None:
        return f"{what} of plant {plant.name}"
    return f"{what} of variant {v.index} of plant {v.nominal_fingerprint[:8]} ({v.nominal_description}), tolerances {v.tolerances}"


def _module_text(plant: Plant) -> str:
    pv = plant.pv
    v = plant.variant_of
    drawn = [k for k, _ in (v.deviations if v is not None else ()) if k.startswith("module.")]
    how = ("the nominal module's current scaled by " + ", ".join(drawn)) if drawn else "the module's parameters"
    rows = [("n_s", pv.n_s, "cells"), ("i_l_ref", pv.i_l_ref, "A"), ("i_o_ref", pv.i_o_ref, "A"), ("r_s", pv.r_s, "ohm"),
            ("r_sh_ref", pv.r_sh_ref, "ohm"), ("a_ref", pv.a_ref, "V"), ("alpha_sc", pv.alpha_sc, "A/K"),
            ("beta_oc", pv.beta_oc, "V/K"), ("gamma_pmp", pv.gamma_pmp, "1/K"), ("adjust", pv.adjust, "%"),
            ("t_ref", pv.t_ref_C, "degC"), ("g_ref", pv.g_ref, "W/m2"), ("eg_ref", pv.eg_ref, "eV"),
            ("deg_dt", pv.deg_dt, "1/K")]
    rows += [(k, getattr(pv, k), "V" if k[0] == "v" else "A") for k in ("i_sc_ref", "v_oc_ref", "v_mp_ref", "i_mp_ref")
             if getattr(pv, k) is not None]
    lines = [f"# PV module of plant '{plant.name}', written by workbench.model.writer.write_plant: the five",
             "# single-diode parameters at reference conditions as solved or drawn (SI units).", "",
             "[meta]", f"name = {json.dumps(pv.name)}",
             f"description = {json.dumps(_description(plant, 'module') + '; ' + how, ensure_ascii=False)}",
             'kind = "single_diode"', "", "[parameters]"]
    lines += [f"{k} = {_q(x, u, how)}" for k, x, u in rows]
    return "\n".join(lines) + "\n"


def _load_text(plant: Plant) -> str:
    ld = plant.load
    rows = [("irradiance_min", ld.irradiance_min, "W/m2"), ("irradiance_max", ld.irradiance_max, "W/m2"),
            ("v_ref_min", ld.v_ref_min, "V"), ("v_ref_max", ld.v_ref_max, "V"),
            ("load_factor_min", ld.load_factor_min, "1"), ("load_factor_max", ld.load_factor_max, "1"),
            ("temperature", ld.temperature_C, "degC"), ("temperature_min", ld.temperature_min_C, "degC"),
            ("temperature_max", ld.temperature_max_C, "degC")]
    src = "as the nominal load file" if plant.variant_of is not None else "written by workbench.model.writer.write_plant"
    lines = [f"# Load and envelope of plant '{plant.name}', written by workbench.model.writer.write_plant.", "",
             "[meta]", f"name = {json.dumps(ld.name)}",
             f"description = {json.dumps(_description(plant, 'load'), ensure_ascii=False)}", "",
             "[load]", f"R_load = {_q(ld.R_load, 'ohm', src)}", "", "[envelope]"]
    lines += [f"{k} = {_q(x, u, src)}" for k, x, u in rows]
    return "\n".join(lines) + "\n"


def _plant_text(plant: Plant, files: Mapping[str, str]) -> str:
    from .fingerprint import plant_description

    v = plant.variant_of
    lines = [f"# Plant {plant_description(plant)}, written by workbench.model.writer.write_plant."]
    if v is not None:
        lines += [f"# Variant {v.index} of plant {v.nominal_fingerprint[:8]} ({v.nominal_description}), drawn from",
                  f"# tolerances {v.tolerances}: the nominal plant's designs run on it as long as its",
                  "# parameters are these (variant_fingerprint)."]
    lines += ["", "[plant]"] + [f"{k} = {json.dumps(f)}" for k, f in files.items()]
    lines += [f"devices = {json.dumps(plant.devices)}", "", "[meta]", f"name = {json.dumps(plant.name)}",
              f"description = {json.dumps(_description(plant, 'plant'), ensure_ascii=False)}"]
    if v is not None:
        lines += [f"nominal_fingerprint = {json.dumps(v.nominal_fingerprint)}",
                  f"variant_fingerprint = {json.dumps(v.fingerprint)}",
                  f"nominal_description = {json.dumps(v.nominal_description, ensure_ascii=False)}"]
        if v.index is not None:
            lines.append(f"variant_index = {v.index}")
        lines += [f"tolerances = {json.dumps(v.tolerances, ensure_ascii=False)}", "", "[meta.deviations]"]
        lines += [f"{json.dumps(k)} = {_num(x)}" for k, x in v.deviations]
    return "\n".join(lines) + "\n"


def _content(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):  # a folder, or a file that is no model file
        return None


def write_plant(plant: Plant, folder) -> Path:
    """Write ``plant`` as model files that :func:`~workbench.model.plant.load_plant` reads back.

    ``folder/<plant>.toml`` names ``converters/<converter>.toml``, ``pv_modules/<module>.toml``
    (the single-diode parameters, kind ``single_diode``) and ``loads/<load>.toml`` beside it,
    every value in SI units as the shortest decimal that reads back as the same double, so the
    plant read back has the same fingerprint.  A variant's plant file records its nominal plant
    in ``[meta]`` (see the module docstring), so ``workbench verify --plant
    FILE`` runs the nominal plant's designs on it.

    Parameters
    ----------
    plant : Plant
    folder : path-like
        Created if missing.  A file already there with other content is not overwritten.

    Returns
    -------
    Path
        The plant file.

    Raises
    ------
    OutputError
        A file of the same name with other content is in the way, or a file cannot be written.
    """
    from ..core.io import atomic_write_text

    check_args("write_plant", plant=(plant, Plant), folder=(folder, PATH))
    folder = Path(folder)
    files = {"pv_module": f"pv_modules/{_stem(plant.pv.name)}.toml",
             "converter": f"converters/{_stem(plant.converter.name)}.toml",
             "load": f"loads/{_stem(plant.load.name)}.toml"}
    texts = {files["converter"]: _converter_text(plant), files["pv_module"]: _module_text(plant),
             files["load"]: _load_text(plant)}
    texts[f"{_stem(plant.name)}.toml"] = _plant_text(plant, files)
    for rel, text in texts.items():
        target = folder / rel
        if target.exists() and _content(target) != text:
            raise OutputError(f"{target} exists with other content (another plant's file of the same name): "
                              "write to another folder")
    for rel, text in texts.items():
        atomic_write_text(folder / rel, text)
    return folder / f"{_stem(plant.name)}.toml"
