"""Label table: synonyms merged, distinct labels kept, every label captioned, mirror map closed."""

from morphostyle.motion.data import labels as L


def test_synonyms_are_merged_and_distinct_labels_kept():
    assert L.merge_style("bandai-1", "old") == L.merge_style("bandai-2", "elderly") == "elderly"
    assert L.merge_style("bandai-1", "tired") == L.merge_style("bandai-2", "exhausted") == "exhausted"
    assert L.merge_style("bandai-1", "masculinity") == L.merge_style("bandai-2", "masculine")
    assert L.merge_style("bandai-1", "childish") != L.merge_style("bandai-2", "youthful")
    assert L.merge_content("bandai-1", "walk") == L.merge_content("bandai-2", "walk")
    assert len(L.STYLES) == 16 and len(L.CONTENTS) == 25


def test_cfg_label_files_are_covered(shared_data):
    for ds, folder in (("bandai-1", "dataset-1"), ("bandai-2", "dataset-2")):
        cfg = shared_data / "bandai-namco" / folder / "cfg"
        prefix = f"{folder}_"
        contents = [ln.strip().removeprefix(prefix) for ln in (cfg / "content_label.txt").read_text().split()]
        styles = [ln.strip().removeprefix(prefix) for ln in (cfg / "style_label.txt").read_text().split()]
        assert set(contents) == set(L.CONTENT_MAP[ds])
        assert set(styles) == set(L.STYLE_MAP[ds])


def test_every_label_has_captions_and_descriptions():
    for c in L.CONTENTS:
        assert len(L.CONTENT_CAPTIONS[c]) >= 3
    for s in L.STYLES:
        assert s in L.STYLE_DESCRIPTIONS and s in L.STYLE_ADVERBS
    caps = L.clip_captions("wave-right-hand", "elderly")
    assert "someone waves with their right hand" in caps and any("old" in c for c in caps)
    assert L.clip_captions(None, None, "walk, veer left")[0] == "a person: walk, veer left"


def test_mirror_map_is_an_involution_over_known_labels():
    for a, b in L.CONTENT_MIRROR.items():
        assert L.CONTENT_MIRROR[b] == a and a in L.CONTENTS and b in L.CONTENTS
    assert L.mirror_content("walk") == "walk" and L.mirror_content(None) is None


def test_markdown_table_lists_every_label():
    table = L.markdown_table()
    for label in L.STYLES + L.CONTENTS:
        assert f"| {label} |" in table
