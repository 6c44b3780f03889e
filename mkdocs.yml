# The documentation site: `make docs` builds it into site/ in strict mode (a broken link or a page
# outside the nav fails the build); the suite builds it too (tests/test_docs.py).
site_name: AMPS
site_description: Attention-modified policy shaping, interactive RL with a sometimes-watching teacher, over Zenoh
repo_url: https://github.com/amps-lab/amps
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, navigation.top, search.highlight, content.code.copy]
  palette: {primary: teal}
markdown_extensions: [tables, admonition, toc: {permalink: true}, pymdownx.superfences]
hooks: [docs/hooks/flags.py]
exclude_docs: |
  hooks/
not_in_nav: |
  /study.toml
nav:
  - Home: index.md
  - Using it:
      - Experiments: experiments.md
      - The system over Zenoh: system.md
      - Deploying: deploying.md
      - Be the teacher: web-teacher.md
      - The study: study.md
      - Recordings: recordings.md
      - What verify checks: verification.md
      - Many runs in one session: lanes.md
      - Noisy attention: noisy-attention.md
  - Reference:
      - Flags: flags.md
      - The design: design.md
      - Tests: testing.md
      - Benchmarks: benchmarks.md
