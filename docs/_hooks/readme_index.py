"""mkdocs hook: the README is the site's front page (``index.md``), its ``docs/...`` links made
relative to the site, so that the front page has one home (README.md); the files a project ships that
it links to (LICENSE, CITATION.cff, CHANGELOG.md) are published beside it, from their one home too."""

from pathlib import Path

from mkdocs.structure.files import File

SHIPPED = ("LICENSE", "CITATION.cff", "CHANGELOG.md")


def on_files(files, config):
    root = Path(config["config_file_path"]).parent
    text = (root / "README.md").read_text().replace("](docs/", "](")
    files.append(File.generated(config, "index.md", content=text))
    for name in SHIPPED:
        files.append(File.generated(config, name, content=(root / name).read_text().replace("](docs/", "](")))
    return files
