"""Reading a `facetalk synth` sequence's `phonemes.tsv` (for scripts/probe_condition.py)."""

# The stress marks `facetalk_synth::articulation::without_stress` drops, the rule of every
# Rust reader of phoneme timings.
STRESS_MARKS = "',%="


def phonemes(tsv):
    """`(start_ms, phoneme)` rows, with the stress marks dropped."""
    rows = []
    for line in open(tsv):
        if "\t" in line:
            ms, p = line.rstrip("\n").split("\t")
            rows.append((int(ms), p.strip().lstrip(STRESS_MARKS)))
    return rows
