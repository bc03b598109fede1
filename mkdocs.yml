# The documentation site, built with MkDocs from the Markdown in docs/:
#   .venv/bin/python -m mkdocs build --strict      (the site in site/; `mkdocs serve` while editing)
# MkDocs because the docs already were Markdown, and `mkdocs build --strict` turns every warning
# (a broken link or anchor, a page left out of the nav) into an error; tests/test_docs.py runs it.
site_name: reflearn
site_description: Learn a better reference for a closed-loop motion stage (hybrid DNN + RBFNN), as FMI co-simulation components
docs_dir: docs
site_dir: site
theme:
  name: mkdocs

# docs/hooks.py: the scenario key table from the schema, and the FMUs' and the Modelica
# library's README files as pages
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code

nav:
  - Home: index.md
  - Guides:
      - First run: first-run.md
      - Your own stage FMU: own-stage.md
      - A real stage by trials: real-stage.md
      - Other hosts: other-hosts.md
      - Continuous operation: continuous.md
      - Sweeps: sweeps.md
      - Isolation and bad inputs: safety.md
      - Extending reflearn: extending.md
  - Results:
      - The paper's tables: results.md
      - The tasks stage users run: tasks.md
      - The Tasks-DNN across training seeds: dnn-seeds.md
      - Changed tasks from learnt ones: transfer.md
      - Changed tasks, held out: transfer-held-out.md
      - Changed tasks, held out from everything: transfer-held-out-2.md
      - Changed tasks, held out (third set): transfer-held-out-3.md
      - XY stage and raster scans: xy-scans.md
      - Speed: speed.md
  - Reference:
      - The method: method.md
      - Python API: api.md
      - Scenario keys: scenario-keys.md
      - "FMU: PiezoStage": fmus/PiezoStage/README.md
      - "FMU: XYStage": fmus/XYStage/README.md
      - "FMU: ReferenceLearner": fmus/ReferenceLearner/README.md
      - "FMU: ReferencePlayer": fmus/ReferencePlayer/README.md
      - "FMU: DnnGenerator": fmus/DnnGenerator/README.md
      - Modelica library: modelica/README.md
