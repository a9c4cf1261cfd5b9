format: jb-book
root: book/intro
parts:
  - caption: Foundations
    chapters:
      - file: book/notation
      - file: book/data
      - file: notebooks/00_data
  - caption: Back matter
    chapters:
      - file: book/references
