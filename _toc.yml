format: jb-book
root: book/intro
parts:
  - caption: Foundations
    chapters:
      - file: book/notation
      - file: book/data
      - file: notebooks/00_data
  - caption: Chapters
    chapters:
      - file: notebooks/01_scene_segmentation
      - file: notebooks/02_vehicle_detection
      - file: notebooks/04_depth_estimation
  - caption: Back matter
    chapters:
      - file: book/references
