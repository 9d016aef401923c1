# Table of contents (Jupyter Book 1.x, format jb-book). Paths are relative to the repo root.
format: jb-book
root: book/intro
parts:
  - caption: Reproduction
    numbered: true
    chapters:
      - file: book/01_problem
      - file: book/02_change_of_variables
      - file: book/03_kernel_estimator
      - file: book/04_benchmark
  - caption: Beyond the paper
    numbered: true
    chapters:
      - file: book/05_measured_data
      - file: book/06_noise
      - file: book/07_robot
      - file: book/08_your_axis
  - caption: Appendix
    numbered: false
    chapters:
      - file: book/a1_scaling
      - file: book/a2_reproducibility
      - file: book/equation_map
      - file: book/glossary
      - file: book/references
