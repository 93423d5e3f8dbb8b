# Parts follow the topics of ../shared/DESIGN.md; one file per source note.
format: jb-book
root: book/intro
parts:
  - caption: About this book
    chapters:
      - file: book/notation
      - file: book/course
      - file: notes/00_template/chapter_template
  - caption: Estimation
    numbered: true
    chapters:
      - file: notes/01_gauss_helmert/gauss_helmert
      - file: notes/02_rao_lemma/rao_lemma
  - caption: Correlated observations
    numbered: true
    chapters:
      - file: notes/03_correlated_means/correlated_means
      - file: notes/03_correlated_means/wrong_covariance
  - caption: Motions
    numbered: true
    chapters:
      - file: notes/04_motions/motions
  - caption: Planes
    numbered: true
    chapters:
      - file: notes/05_planes/centroid_form
      - file: notes/05_planes/planes_from_points
      - file: notes/05_planes/similarity_from_planes
  - caption: Triangulation
    numbered: true
    chapters:
      - file: notes/06_triangulation/triangulation_rule_of_thumb
      - file: notes/06_triangulation/triangulation_directions
  - caption: Tracking probes
    numbered: true
    chapters:
      - file: notes/07_tracking_probes/tracking_probes
  - caption: Real data
    numbered: true
    chapters:
      - file: notes/08_real_data/real_data
  - caption: Package reference
    chapters:
      - file: book/api/index
        sections:
          - file: book/api/errors
          - file: book/api/validation
          - file: book/api/lie
          - file: book/api/stats
          - file: book/api/symbolic
          - file: book/api/ledger
          - file: book/api/style
          - file: book/api/ghm
          - file: book/api/rao
          - file: book/api/means
          - file: book/api/motions
          - file: book/api/planes
          - file: book/api/triangulation
          - file: book/api/probes
          - file: book/api/reconstruction
  - caption: Back matter
    chapters:
      - file: book/errata
      - file: book/proof_strength
      - file: book/bibliography
