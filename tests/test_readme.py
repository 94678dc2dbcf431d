"""The README stays a user page: under 2,000 words, and every file it links exists."""

from pathlib import Path
import re

ROOT = Path(__file__).resolve().parents[1]


def test_readme_is_short_and_its_links_resolve() -> None:
    text = (ROOT / 'README.md').read_text()
    words = len(text.split())
    assert words < 2000, f'README.md has {words} words: move detail to docs/'
    links = re.findall(r'\]\(([^)#\s]+)(?:#[^)]*)?\)', text)
    assert len(links) >= 15
    missing = [link for link in links if not (ROOT / link).exists()]
    assert not missing, f'README.md links to missing files: {missing}'


def test_docs_links_resolve() -> None:
    missing = []
    for page in sorted((ROOT / 'docs').glob('*.md')):
        for link in re.findall(r'\]\(([^)#\s]+)(?:#[^)]*)?\)', page.read_text()):
            if '://' not in link and not (page.parent / link).exists():
                missing.append(f'{page.name}: {link}')
    assert not missing, missing
