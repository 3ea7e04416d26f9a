"""The dataset card: ``DatasetCard.from_template``'s text over ``loading_script/``.

The YAML's ``configs:`` (data files per split) and ``dataset_info:`` (features,
split sizes) are generated from ``tomd_info.json`` and the schema, never hand
edited; ``datasets`` reads both (``dataset_info`` split sizes are verified when
a split is loaded). The prose is the Jinja template ``card_template.md``
(``{{ card_data }}`` is the YAML), filled by :func:`render_template` (what
``huggingface_hub``'s ``from_template`` does), which the model cards use too.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import jinja2
import jinja2.meta
import yaml

from tomd_datasets._markdown import markdown_table
from tomd_datasets.dataset import schema
from tomd_datasets.errors import DatasetError

if TYPE_CHECKING:
    from huggingface_hub import CardData, RepoCard

__all__ = [
    "card_data",
    "card_from_template",
    "card_yaml",
    "citation",
    "render_card",
    "render_template",
    "template_dir",
]

_TEMPLATE = "card_template.md"
_METADATA = "card_metadata.yaml"
_CITATION = "citation.bib"

CardT = TypeVar("CardT", bound="RepoCard")


def template_dir() -> Path:
    """The repository's ``loading_script/`` folder (card template and YAML pieces).

    Raises:
        DatasetError: the folder is missing (an installation without it).
    """
    try:  # an installed wheel ships the folder as tomd_datasets.loading_script
        shipped = Path(str(resources.files("tomd_datasets.loading_script")))
        if (shipped / _TEMPLATE).is_file():
            return shipped
    except (ModuleNotFoundError, TypeError):
        pass
    here = Path(__file__).resolve()
    for anc in here.parents:
        cand = anc / "loading_script"
        if (cand / _TEMPLATE).is_file():
            return cand
    raise DatasetError(
        f"loading_script/{_TEMPLATE} not found next to the tomd_datasets package; "
        "install tomd-datasets from its source tree (pip install -e .)"
    )


def citation() -> str:
    """The paper's BibTeX entry (``loading_script/citation.bib``): the card's and Croissant's.

    Raises:
        DatasetError: the file is missing.
    """
    path = template_dir() / _CITATION
    try:
        return path.read_text(encoding="utf-8")
    except OSError as err:
        raise DatasetError(f"{path}: cannot be read ({err})") from err


def render_template(
    data: CardData,
    template: Path,
    *,
    error: type[Exception] = DatasetError,
    **values: Any,
) -> str:
    """The text ``RepoCard.from_template(data, template_path=template, **values)`` writes.

    ``huggingface_hub``'s own recipe: the Jinja template rendered with the
    card data's fields and ``values``, ``{{ card_data }}`` being the data's
    YAML; done here so that writing a card does not import ``huggingface_hub``'s
    ``repocard`` and, with it, the Hub client (about 0.6 s of start-up per
    process). ``tests/tomd_datasets/dataset/test_card.py`` checks the text
    against ``DatasetCard.from_template``'s. Jinja leaves an unknown name
    empty; here it is an error instead.

    Raises:
        error: the template names a value that is not given, or is not valid Jinja.
    """
    text = template.read_text(encoding="utf-8")
    try:
        names = jinja2.meta.find_undeclared_variables(jinja2.Environment().parse(text))
    except jinja2.TemplateSyntaxError as err:
        raise error(f"{template}: line {err.lineno}: {err.message}") from err
    unknown = sorted(names - set(values) - {"card_data"})
    if unknown:
        raise error(f"{template}: unknown placeholder(s) {', '.join(unknown)}")
    kwargs = {**data.to_dict(), **values}  # type: ignore[no-untyped-call]  # the values win, as in from_template
    out: str = jinja2.Template(text).render(card_data=data.to_yaml(), **kwargs)
    return out


def card_from_template(
    card_cls: type[CardT],
    data: CardData,
    template: Path,
    *,
    error: type[Exception] = DatasetError,
    **values: Any,
) -> CardT:
    """``card_cls.from_template(data, template_path=template, **values)``, names checked first.

    ``card_cls`` is ``huggingface_hub``'s ``DatasetCard`` or ``ModelCard`` and
    ``data`` its card data; the text is :func:`render_template`'s.

    Raises:
        error: the template names a value that is not given, or is not valid Jinja.
    """
    return card_cls(render_template(data, template, error=error, **values))


def _dropped(acc: dict[str, Any]) -> str:
    """``3 (no left image in tolerance: 2, corrupt point cloud: 1)`` or ``0``."""
    drops: dict[str, int] = acc.get("dropped", {})
    total = sum(drops.values())
    if not total:
        return "0"
    return f"{total} (" + ", ".join(f"{k}: {v}" for k, v in sorted(drops.items())) + ")"


def _messages(acc: dict[str, Any]) -> str:
    """Per-stream messages read, e.g. ``lidar 100, left 100, imu 4000``."""
    msgs: dict[str, int] = acc.get("messages", {})
    return ", ".join(f"{k} {v}" for k, v in sorted(msgs.items())) or "-"


def _size_category(n: int) -> str:
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K")):
        if n < limit:
            return name
    return "100K<n<1M"


def _dataset_info(info: dict[str, Any]) -> list[dict[str, Any]] | dict[str, Any]:
    """``dataset_info:`` as ``datasets``' ``DatasetInfosDict.to_dataset_card_data`` writes it.

    Per config, by name: the config name, the features, the splits' sizes
    (name, bytes, examples), the download and dataset sizes. One config is a
    mapping rather than a list, without its name if that is ``default``.
    """
    infos = [
        {
            "config_name": name,
            "features": schema.features_yaml(),  # a fresh list each: YAML would anchor a shared one
            "splits": [
                {"name": s, "num_bytes": v["num_bytes"], "num_examples": v["num_examples"]}
                for s, v in c["splits"].items()
            ],
            "download_size": c["download_size"],
            "dataset_size": c["dataset_size"],
        }
        for name, c in sorted(info["configs"].items())
    ]
    if len(infos) != 1:
        return infos
    only = infos[0]
    if only["config_name"] == "default":
        del only["config_name"]
    return only


def _configs(info: dict[str, Any]) -> list[dict[str, Any]]:
    """``configs:`` as ``datasets``' ``MetadataConfigs`` writes it: by name, files per split."""
    out = []
    for name, c in sorted(info["configs"].items()):
        data_files = [
            {"split": split, "path": v["patterns"][0] if len(v["patterns"]) == 1 else v["patterns"]}
            for split, v in c["splits"].items()
        ]
        entry: dict[str, Any] = {"config_name": name, "data_files": data_files}
        if name == info["default_config"]:
            entry["default"] = True
        out.append(entry)
    return out


def card_data(info: dict[str, Any], static: dict[str, Any] | None = None) -> Any:
    """The card's metadata as ``huggingface_hub.DatasetCardData``.

    The static keys (``loading_script/card_metadata.yaml``) come first, then
    the generated ones. ``configs:`` and ``dataset_info:`` are written in the
    form ``datasets``' ``MetadataConfigs`` and ``DatasetInfosDict`` write
    (``tests/tomd_datasets/dataset/test_card.py`` checks the YAML against
    theirs), without importing ``datasets``: ``tomd convert`` does not load it.
    """
    # huggingface_hub's card data alone: its repocard module imports the Hub client
    from huggingface_hub.repocard_data import DatasetCardData

    fields: dict[str, Any] = dict(static or {})
    fields["license"] = info["settings"]["license"]
    fields["tomd_format_version"] = info["format_version"]
    total = sum(
        sum(s["num_examples"] for s in c["splits"].values())
        for name, c in info["configs"].items()
        if name != schema.SEQUENCES
    ) or sum(s["num_examples"] for c in info["configs"].values() for s in c["splits"].values())
    fields["size_categories"] = [_size_category(total)]
    data = DatasetCardData(**fields)
    if info["configs"]:
        data["configs"] = _configs(info)
        data["dataset_info"] = _dataset_info(info)
    return data


def card_yaml(info: dict[str, Any], static: dict[str, Any] | None = None) -> dict[str, Any]:
    """The card's front matter as a dict (what :func:`card_data` holds)."""
    out: dict[str, Any] = card_data(info, static).to_dict()
    return out


def _pass_through(info: dict[str, Any]) -> str:
    """``left: 90 of 90 images are the recorded bytes; right: ...``."""
    pt = info.get("pass_through", {})
    parts = []
    for col in (schema.LEFT, schema.RIGHT):
        stored = pt.get("stored", {}).get(col, 0)
        if stored:
            passed = pt.get("passed", {}).get(col, 0)
            parts.append(f"`{col}`: {passed} of {stored} images are the recorded bytes")
    if not info["settings"].get("pass_through", True):
        parts.append("pass-through was switched off: every image was re-encoded")
    return "; ".join(parts) + "." if parts else "no images."


def _configs_table(info: dict[str, Any]) -> str:
    rows = [
        [
            f"`{name}`" + (" (default)" if name == info["default_config"] else ""),
            ", ".join(f"`{s}`" for s in c["splits"]),
            sum(
                v["num_examples"]
                for s, v in c["splits"].items()
                if s not in schema.TEST_GROUPS.values()
            ),
        ]
        for name, c in info["configs"].items()
    ]
    return markdown_table(["config", "splits", "frames"], rows)


def _splits_table(info: dict[str, Any]) -> str:
    rows = [
        [
            f"`{name}`",
            f"`{s}`",
            v["num_examples"],
            len(v["files"]),
            ", ".join(f"`{p}`" for p in v["patterns"]),
        ]
        for name, c in info["configs"].items()
        for s, v in c["splits"].items()
    ]
    return markdown_table(["config", "split", "frames", "files", "data_files"], rows)


def _sources_table(info: dict[str, Any]) -> str:
    rows = []
    for s in info["sources"]:
        acc = info["accounting"][s["sequence"]]
        rows.append(
            [
                f"`{s['sequence']}`",
                s["kind"],
                "x".join(str(v) for v in s["image_size"]),
                s["calibration"],
                acc["lidar_read"],
                acc["kept"],
                _dropped(acc),
                acc["annotations"]["matched"],
                _messages(acc),
            ]
        )
    header = [
        "sequence",
        "kind",
        "image",
        "calibration",
        "LiDAR read",
        "frames kept",
        "dropped (by reason)",
        "labelled",
        "messages read",
    ]
    return markdown_table(header, rows)


def _notes(info: dict[str, Any]) -> str:
    notes = [*info.get("notes", [])]
    for c in info["configs"].values():
        notes += c.get("notes", [])
    notes += [f"{k} omitted: {v}" for k, v in info.get("omitted", {}).items()]
    return "\n".join(f"- {n}" for n in notes)


def render_card(info: dict[str, Any], *, repo: str = "tomd") -> str:
    """README.md text: YAML front matter, then the template's prose filled from ``info``.

    Raises:
        DatasetError: the template is missing or names an unknown placeholder.
    """
    tdir = template_dir()
    static = yaml.safe_load((tdir / _METADATA).read_text(encoding="utf-8")) or {}
    return render_template(
        card_data(info, static),
        tdir / _TEMPLATE,
        writer=info["writer"],
        requires=info["requires"],
        format_version=info["format_version"],
        repo=repo,
        ratios=":".join(f"{r:g}" for r in info["settings"]["ratios"]),
        seed=str(info["settings"]["seed"]),
        completion=info["settings"]["completion"],
        license=info["settings"]["license"],
        configs_table=_configs_table(info),
        splits_table=_splits_table(info),
        pass_through=_pass_through(info),
        notes=_notes(info),
        columns_table=markdown_table(
            ["column", "content"], [[f"`{k}`", v] for k, v in schema.COLUMNS.items()]
        ),
        sources_table=_sources_table(info),
        citation=citation(),
        croissant_version=schema.CROISSANT_VERSION,
    )
