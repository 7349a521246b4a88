"""Reading a `facetalk synth` sequence's `phonemes.tsv` (shared by the analysis scripts)."""


def phonemes(tsv):
    """`(start_ms, phoneme)` rows, with the stress marks (`'`, `,`, `%`, `=`) dropped."""
    rows = []
    for line in open(tsv):
        if "\t" in line:
            ms, p = line.rstrip("\n").split("\t")
            rows.append((int(ms), p.strip().lstrip("',%=")))
    return rows
