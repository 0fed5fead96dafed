"""mkdocs hook: the README is the site's front page (``index.md``), its ``docs/...`` links made
relative to the site, so that the front page has one home (README.md)."""

from pathlib import Path

from mkdocs.structure.files import File


def on_files(files, config):
    readme = Path(config["config_file_path"]).parent / "README.md"
    text = readme.read_text().replace("](docs/", "](")
    files.append(File.generated(config, "index.md", content=text))
    return files
