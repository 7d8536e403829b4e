"""The detector's classes in score order: the paper's four (benign, then its three attacks). Scores, tables and the
alarm labels of a result all index them."""

DETECTOR_LABELS = ("benign", "poltergeist", "snal", "esia")
