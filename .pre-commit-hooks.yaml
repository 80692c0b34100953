# pre-commit (https://pre-commit.com) hooks of this repository. In a project's
# .pre-commit-config.yaml:
#   - repo: <this repository's URL>
#     rev: <a tag or commit>
#     hooks:
#       - id: ethiplan-check
# The hook installs ethiplan without its training extra (no torch): seconds.
- id: ethiplan-check
  name: ethiplan check
  description: Parse, validate and model-check ethiplan specs (.eth); fails on an invalid or infeasible spec.
  entry: ethiplan check
  language: python
  files: \.eth$
  types: [file]
