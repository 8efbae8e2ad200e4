"""The text tokenizer: a small BPE trained on the project's own text, saved as tokenizer.json.

Byte-free BPE over a Metaspace pre-tokenizer with every lowercase letter and digit in its
alphabet, so an unseen word still spells out instead of collapsing to <unk>. A Llama
checkpoint's own tokenizer.json loads through the same class (its special tokens are the
same strings). The 256 action ids sit after the text ids (the project tokenizer) or on the
least used tail of a pretrained vocabulary (OpenVLA); see vlas_policy.action_tokens.
"""

from __future__ import annotations

import string
from collections.abc import Iterable
from pathlib import Path

from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, trainers

PAD, UNK, BOS, EOS = "<pad>", "<unk>", "<s>", "</s>"
SPECIAL_TOKENS = [PAD, UNK, BOS, EOS, "<go>", "<stop>"]
ALPHABET = list(string.ascii_lowercase + string.digits + string.punctuation)


class TextTokenizer:
    """Ids for text in and out of the LLM; knows the special ids the prompt needs."""

    def __init__(self, tokenizer: Tokenizer):
        self.tk = tokenizer
        self.bos_id = self._require(BOS)
        self.eos_id = self._require(EOS)
        pad = tokenizer.token_to_id(PAD)
        self.pad_id = self.eos_id if pad is None else pad

    def _require(self, token: str) -> int:
        tid = self.tk.token_to_id(token)
        if tid is None:
            raise ValueError(f"tokenizer has no {token!r} token")
        return tid

    def token_id(self, token: str) -> int:
        return self._require(token)

    @property
    def n_text(self) -> int:
        """Text ids are 0 .. n_text-1 (including added special tokens)."""
        return self.tk.get_vocab_size(with_added_tokens=True)

    def encode(self, text: str) -> list[int]:
        return self.tk.encode(text, add_special_tokens=False).ids

    def decode(self, ids: Iterable[int]) -> str:
        keep = [i for i in ids if 0 <= i < self.n_text]
        return self.tk.decode(keep, skip_special_tokens=True).strip()

    def save(self, path: str | Path) -> None:
        self.tk.save(str(path))

    @classmethod
    def load(cls, path: str | Path) -> TextTokenizer:
        return cls(Tokenizer.from_file(str(path)))

    @classmethod
    def train(cls, texts: Iterable[str], vocab_size: int = 2000) -> TextTokenizer:
        """BPE on `texts` (instructions, knowledge, answers, prompt markers), lowercased."""
        tk = Tokenizer(models.BPE(unk_token=UNK))
        tk.normalizer = normalizers.Sequence([normalizers.NFKC(), normalizers.Lowercase()])
        tk.pre_tokenizer = pre_tokenizers.Sequence(
            [pre_tokenizers.Punctuation(), pre_tokenizers.Metaspace()]
        )
        tk.decoder = decoders.Metaspace()
        trainer = trainers.BpeTrainer(
            vocab_size=vocab_size,
            min_frequency=1,
            special_tokens=SPECIAL_TOKENS,
            initial_alphabet=ALPHABET,
            show_progress=False,
        )
        tk.train_from_iterator(texts, trainer=trainer)
        return cls(tk)
