from __future__ import annotations

import numpy as np
import pytest

from dsg_env.perception.text import (
    LABEL_MATCH_THRESHOLD,
    TextEmbedder,
    humanize_label,
    label_similarity,
    similarity_matrix,
)


@pytest.mark.parametrize(
    ("label", "words"),
    [
        ("CoffeeTable", "coffee table"),
        ("TVStand", "tv stand"),
        ("Mug", "mug"),
        ("SoapBottle", "soap bottle"),
        ("Mug|+01.10|+00.85|-00.52", "mug"),
        ("coffee_table", "coffee table"),
        ("  House  Plant ", "house plant"),
        ("Shelf2", "shelf 2"),
    ],
)
def test_humanize_label(label, words):
    assert humanize_label(label) == words


def test_embeddings_unit_cached_and_deterministic(embedder):
    e = embedder.embed(["Mug", "CoffeeTable", "Mug"])
    assert e.shape == (3, 384) and e.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(e[0], e[2])
    # "coffee table" and the CamelCase type are the same text, so the same cached row
    np.testing.assert_array_equal(embedder.embed_one("coffee table"), e[1])
    n = embedder.cache_info()["encoded"]
    embedder.embed(["Mug", "coffee table", "CoffeeTable"])
    assert embedder.cache_info()["encoded"] == n  # all hits
    with pytest.raises(TypeError):
        embedder.embed("Mug")
    with pytest.raises(ValueError, match="empty"):
        embedder.embed(["|x"])


def test_lru_cache_evicts():
    from dsg_env.perception.text import get_text_embedder

    small = TextEmbedder(cache_size=2)
    small._model = get_text_embedder().model  # share the loaded weights, own cache
    small.embed(["Apple", "Bowl", "Cup"])
    assert small.cache_info()["size"] == 2
    small.embed(["Cup"])
    assert small.n_encoded == 3  # Cup still cached
    small.embed(["Apple"])
    assert small.n_encoded == 4  # Apple was evicted


def test_similar_types_are_closer(embedder):
    mug_cup = label_similarity("Mug", "Cup", embedder)
    mug_sofa = label_similarity("Mug", "Sofa", embedder)
    assert mug_cup > mug_sofa + 0.2
    assert label_similarity("CoffeeTable", "SideTable", embedder) > label_similarity(
        "CoffeeTable", "Apple", embedder
    )
    assert label_similarity("Mug", "mug", embedder) == pytest.approx(1.0, abs=1e-5)
    assert label_similarity("Mug", "Sofa", embedder) < LABEL_MATCH_THRESHOLD


def test_similarity_matrix(embedder):
    a, b = ["Mug", "Sofa", "Apple"], ["Cup", "ArmChair"]
    s = similarity_matrix(a, b, embedder)
    assert s.shape == (3, 2) and s.dtype == np.float32
    assert s[0, 0] == pytest.approx(label_similarity("Mug", "Cup", embedder), abs=1e-6)
    assert np.argmax(s[:, 1]) == 1  # sofa is closest to armchair
    assert similarity_matrix([], b, embedder).shape == (0, 2)
    sym = similarity_matrix(a, a, embedder)
    np.testing.assert_allclose(sym, sym.T, atol=1e-6)
    np.testing.assert_allclose(np.diag(sym), 1.0, atol=1e-5)


def test_text_model_loads_quietly(capfd):
    """No "Loading weights" bar per process; transformers' own progress-bar setting is left as it was."""
    from transformers.utils import logging as hf_logging

    assert hf_logging.is_progress_bar_enabled()
    TextEmbedder().embed(["mug"])  # a new embedder loads the model again
    err = capfd.readouterr().err
    assert "Loading weights" not in err and "it/s" not in err
    assert hf_logging.is_progress_bar_enabled()
