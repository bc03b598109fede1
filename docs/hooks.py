"""MkDocs hooks of the documentation site (`hooks:` in mkdocs.yml).

- The scenario key table of docs/scenario-keys.md is put in at build time from the schema,
  by the same generator that writes scenarios/README.md's table (reflearn.scenario.key_table),
  so the two cannot drift apart and the table is never copied by hand.
- The FMUs' and the Modelica library's own README files (fmus/*/README.md, modelica/README.md)
  become pages of the site under their repository paths, so their links to one another
  (`../XYStage/README.md`) work in the site as they do in the repository.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File

REPO = Path(__file__).resolve().parents[1]
KEY_PAGE = "scenario-keys.md"
KEY_BLOCK = re.compile(r"<!-- key table:.*?-->.*?<!-- end of key table -->", re.S)


def repository_pages() -> list[str]:
    """The README files outside docs/ that the site shows, as paths relative to the repository
    (and to the site's root)."""
    return sorted(p.relative_to(REPO).as_posix() for p in REPO.glob("fmus/*/README.md")) + ["modelica/README.md"]


def key_table() -> str:
    """The checkout's key table: its python/ first, whichever reflearn runs mkdocs."""
    source = str(REPO / "python")
    if source not in sys.path:
        sys.path.insert(0, source)
    from reflearn.scenario import key_table as table
    return table()


def on_files(files, config):
    for rel in repository_pages():
        if files.get_file_from_path(rel) is None:
            files.append(File.generated(config, rel, abs_src_path=str(REPO / rel)))
    return files


def on_page_markdown(markdown, page, config, files):
    if page.file.src_uri != KEY_PAGE:
        return markdown
    if len(KEY_BLOCK.findall(markdown)) != 1:
        raise PluginError(f"docs/{KEY_PAGE}: expected one '<!-- key table: ... -->' ... "
                          "'<!-- end of key table -->' block for the generated key table")
    table = key_table()
    return KEY_BLOCK.sub(lambda _: table, markdown)
