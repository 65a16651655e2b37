"""Open a WordNet 3.0 database directory with nltk's WordNet reader.

Debian's ``wordnet-base`` package installs the WordNet 3.0 database files (``data.*``, ``index.*``, ``*.exc``) under
``/usr/share/wordnet``. nltk's ``WordNetCorpusReader`` reads that format but needs two things the directory lacks:

- the ``lexnames`` file (lexicographer file numbers and names; Debian leaves it out, see its README.Debian). Its
  content is fixed for WordNet 3.0 and listed in the ``lexnames(5WN)`` manual page; :data:`LEXNAMES` holds it.
- read permission from nltk's path guard, which only opens files below a directory in ``nltk.data.path``.

:func:`open_wordnet` therefore copies the database files into a private temporary directory, writes ``lexnames``
there, adds that directory to ``nltk.data.path`` while the reader is in use, and removes both afterwards. Nothing
is downloaded. The reader's mapping of the database onto nltk's own WordNet 3.0 copy (used for multilingual
look-ups, it needs nltk's downloadable ``wordnet`` corpus) is switched off: the database *is* WordNet 3.0, which
:func:`open_wordnet` checks from the version line of ``data.adj``.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

__all__ = ["DEFAULT_DIR", "DATABASE_FILES", "LEXNAMES", "INSTALL_HINT", "WordNetMissing", "open_wordnet"]

DEFAULT_DIR = Path("/usr/share/wordnet")

#: The files nltk's reader opens when it starts (``data.noun`` is read for the nouns; the other data files only
#: for the adjective-satellite scan and the version line).
DATABASE_FILES = tuple(
    f"{kind}.{pos}" for kind in ("data", "index") for pos in ("noun", "verb", "adj", "adv")
) + tuple(f"{pos}.exc" for pos in ("noun", "verb", "adj", "adv"))

#: Lexicographer file names of WordNet 3.0, numbered from 00 (``lexnames(5WN)``).
LEXNAMES = (
    "adj.all", "adj.pert", "adv.all", "noun.Tops", "noun.act", "noun.animal", "noun.artifact", "noun.attribute",
    "noun.body", "noun.cognition", "noun.communication", "noun.event", "noun.feeling", "noun.food", "noun.group",
    "noun.location", "noun.motive", "noun.object", "noun.person", "noun.phenomenon", "noun.plant",
    "noun.possession", "noun.process", "noun.quantity", "noun.relation", "noun.shape", "noun.state",
    "noun.substance", "noun.time", "verb.body", "verb.change", "verb.cognition", "verb.communication",
    "verb.competition", "verb.consumption", "verb.contact", "verb.creation", "verb.emotion", "verb.motion",
    "verb.perception", "verb.possession", "verb.social", "verb.stative", "verb.weather", "adj.ppl",
)
_CATEGORY = {"noun": 1, "verb": 2, "adj": 3, "adv": 4}  # the third lexnames column (syntactic category)

INSTALL_HINT = (
    "The WordNet 3.0 database is needed. On Debian or Ubuntu: `sudo apt-get install wordnet-base` (it installs the "
    f"files under {DEFAULT_DIR}); elsewhere, unpack WordNet 3.0's `dict/` directory and pass it with --wordnet-dir. "
    "The reader is nltk: `pip install -r examples/wordnet/requirements.txt`. Nothing is downloaded at run time."
)


class WordNetMissing(FileNotFoundError):
    """The database directory, one of its files, or nltk is missing; the message says how to install it."""


def lexnames_text() -> str:
    """The ``lexnames`` file: ``NN<TAB>name<TAB>category`` per line."""
    return "".join(f"{i:02d}\t{name}\t{_CATEGORY[name.split('.')[0]]}\n" for i, name in enumerate(LEXNAMES))


def _reader_class():
    try:
        from nltk.corpus.reader.wordnet import WordNetCorpusReader
    except ImportError as exc:  # pragma: no cover - exercised only without nltk
        raise WordNetMissing(f"nltk is not installed ({exc}). {INSTALL_HINT}") from exc

    class WordNet30Reader(WordNetCorpusReader):
        """nltk's reader for a WordNet 3.0 directory, without the mapping onto nltk's own WordNet copy."""

        def map_wn(self, version="wordnet"):
            return None

    return WordNet30Reader


@contextlib.contextmanager
def open_wordnet(root: str | Path = DEFAULT_DIR) -> Iterator[object]:
    """Yield an nltk ``WordNetCorpusReader`` over the WordNet 3.0 database in ``root``.

    Raises :class:`WordNetMissing` (with the install instructions) when ``root`` or a file of
    :data:`DATABASE_FILES` is missing or nltk is not installed, and ``ValueError`` when the database is not
    WordNet 3.0. The reader is valid only inside the ``with`` block.
    """
    root = Path(root)
    if not root.is_dir():
        raise WordNetMissing(f"no WordNet database directory at {root}. {INSTALL_HINT}")
    missing = [name for name in DATABASE_FILES if not (root / name).is_file()]
    if missing:
        raise WordNetMissing(f"the WordNet directory {root} lacks {', '.join(missing)}. {INSTALL_HINT}")
    reader_class = _reader_class()
    import nltk.data

    with tempfile.TemporaryDirectory(prefix="hypgeo-wordnet-") as tmp:
        stage = Path(tmp).resolve()
        for name in DATABASE_FILES:
            shutil.copyfile(root / name, stage / name)
        (stage / "lexnames").write_text(lexnames_text())
        nltk.data.path.append(str(stage))
        try:
            with warnings.catch_warnings():
                # "The multilingual functions are not available with this Wordnet version": expected, no OMW.
                warnings.simplefilter("ignore", UserWarning)
                reader = reader_class(str(stage), None)
            version = reader.get_version()
            if version != "3.0":
                raise ValueError(f"{root} holds WordNet {version!r}, not WordNet 3.0 (the version of the paper)")
            yield reader
        finally:
            nltk.data.path.remove(str(stage))
