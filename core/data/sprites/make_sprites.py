"""Draw the procedural editor's sprite set with PIL (no external assets): ``python make_sprites.py``.

Each sprite is drawn at 4x (256 px) with PIL's ImageDraw primitives and downsampled to 64x64 RGBA
(LANCZOS) for smooth alpha edges. Convention read by ``roboart.core.editors.sprites``: *grey*
pixels (HSV saturation < 0.12) are the tintable body, shaded from dark to light, and take the
factor's ``target_color``; *coloured* pixels (flame, skin, leaves, screen) keep their colour.
``sprites.json`` lists each sprite's default colour, size class and the words that name it.
Deterministic: re-running rewrites byte-identical PNGs for a given Pillow version.
"""
from __future__ import annotations

import json
from pathlib import Path

from PIL import Image, ImageDraw

S = 256  # drawing canvas; saved at OUT
OUT = 64
HERE = Path(__file__).resolve().parent


def grey(v: int, a: int = 255) -> tuple[int, int, int, int]:
    return (v, v, v, a)


def shaded_columns(d: ImageDraw.ImageDraw, x0: int, x1: int, top, bottom, lo: int = 120, hi: int = 235) -> None:
    """Fill columns x0..x1 between top(x) and bottom(x) with a left-lit grey gradient (a cylinder)."""
    for x in range(x0, x1):
        t = (x - x0) / max(1, x1 - x0 - 1)
        light = hi - (hi - lo) * abs(t - 0.3) / 0.7
        d.line([(x, top(x)), (x, bottom(x))], fill=grey(int(light)))


def trash_can(d):
    shaded_columns(d, 58, 198, top=lambda x: 40, bottom=lambda x: 238 - abs(x - 128) // 8)
    for x in range(80, 190, 24):  # vertical ribs
        d.line([(x, 56), (x, 226)], fill=grey(110), width=5)
    d.ellipse([48, 24, 208, 60], fill=grey(90), outline=grey(200), width=6)  # rim and opening


def laptop(d):
    d.polygon([(40, 30), (216, 30), (206, 140), (50, 140)], fill=grey(70))  # lid
    d.polygon([(56, 42), (200, 42), (192, 128), (64, 128)], fill=(30, 45, 90, 255))  # screen
    d.polygon([(50, 140), (206, 140), (240, 226), (16, 226)], fill=grey(200))  # base
    for row in range(4):  # keyboard
        y = 154 + row * 15
        d.line([(64 - row * 6, y), (192 + row * 6, y)], fill=grey(120), width=8)
    d.rectangle([104, 208, 152, 220], fill=grey(150))  # touchpad


def candle(d):
    shaded_columns(d, 78, 178, top=lambda x: 96, bottom=lambda x: 236, lo=170, hi=250)
    d.ellipse([78, 82, 178, 110], fill=grey(235), outline=grey(200), width=3)
    d.line([(128, 96), (128, 74)], fill=grey(30), width=6)  # wick
    d.ellipse([112, 20, 144, 80], fill=(250, 170, 30, 255))  # flame
    d.ellipse([120, 44, 136, 76], fill=(255, 240, 150, 255))


def cup(d):
    d.ellipse([168, 90, 236, 180], outline=grey(160), width=18)  # handle
    shaded_columns(d, 52, 188, top=lambda x: 60, bottom=lambda x: 222 - abs(x - 120) // 5)
    d.ellipse([52, 44, 188, 80], fill=grey(90), outline=grey(220), width=6)


def bottle(d):
    shaded_columns(d, 84, 172, top=lambda x: 100, bottom=lambda x: 240)
    d.polygon([(84, 104), (172, 104), (146, 64), (110, 64)], fill=grey(190))  # shoulder
    shaded_columns(d, 110, 146, top=lambda x: 30, bottom=lambda x: 70)  # neck
    d.rectangle([106, 12, 150, 34], fill=grey(60))  # cap
    d.rectangle([84, 150, 172, 196], fill=grey(245))  # label


def box(d):
    d.polygon([(128, 30), (232, 80), (128, 130), (24, 80)], fill=grey(235))  # top
    d.polygon([(24, 80), (128, 130), (128, 240), (24, 190)], fill=grey(170))  # left
    d.polygon([(232, 80), (128, 130), (128, 240), (232, 190)], fill=grey(125))  # right
    d.line([(76, 55), (180, 105)], fill=grey(200), width=10)  # tape


def ball(d):
    for r in range(100, 0, -2):  # radial shading, lit from the top left
        v = int(120 + 130 * (1 - r / 100))
        cx, cy = 128 - (100 - r) * 0.3, 128 - (100 - r) * 0.3
        d.ellipse([cx - r, cy - r, cx + r, cy + r], fill=grey(v))


def plant(d):
    for i, (x, y) in enumerate([(80, 40), (128, 16), (176, 40), (60, 90), (196, 90), (128, 70)]):
        d.ellipse([x - 34, y - 20, x + 34, y + 44], fill=(40 + 10 * i, 140 + 8 * i, 50, 255))
    d.polygon([(70, 140), (186, 140), (170, 240), (86, 240)], fill=grey(180))  # pot
    d.rectangle([62, 128, 194, 150], fill=grey(215))


def book(d):
    d.polygon([(40, 60), (200, 40), (224, 200), (64, 224)], fill=(240, 228, 196, 255))  # pages
    d.polygon([(30, 50), (190, 30), (214, 190), (54, 214)], fill=grey(200))  # cover
    d.line([(30, 50), (54, 214)], fill=grey(110), width=14)  # spine
    d.rectangle([90, 80, 160, 100], fill=grey(240))  # title plate


def person(d):
    d.rectangle([92, 168, 122, 254], fill=(40, 45, 75, 255))  # legs
    d.rectangle([134, 168, 164, 254], fill=(40, 45, 75, 255))
    d.rounded_rectangle([76, 66, 180, 178], radius=22, fill=grey(200))  # shirt (tinted)
    d.rounded_rectangle([52, 72, 80, 170], radius=12, fill=grey(175))  # arms
    d.rounded_rectangle([176, 72, 204, 170], radius=12, fill=grey(175))
    d.ellipse([100, 10, 156, 66], fill=(225, 180, 150, 255))  # face
    d.chord([98, 6, 158, 46], 180, 360, fill=(70, 45, 30, 255))  # hair


# name -> (drawing, default colour, size class, words that name it in a typed prompt)
SPRITES = {
    "trash_can": (trash_can, "black", "large", ["trash can", "trashcan", "garbage can", "bin", "dustbin",
                                                   "wastebasket", "waste bin", "trash"]),
    "laptop": (laptop, "grey", "large", ["laptop", "computer", "notebook computer"]),
    "candle": (candle, "cream", "small", ["scented candle", "candle"]),
    "cup": (cup, "white", "small", ["cup", "mug", "coffee cup"]),
    "bottle": (bottle, "green", "small", ["bottle", "water bottle"]),
    "box": (box, "brown", "large", ["box", "cardboard box", "carton", "package", "crate"]),
    "ball": (ball, "red", "small", ["ball"]),
    "plant": (plant, "orange", "large", ["plant", "potted plant", "flower pot"]),
    "book": (book, "blue", "small", ["book", "notebook"]),
    "person": (person, "blue", "large", ["person", "human", "man", "woman", "people", "someone"]),
}


def main() -> None:
    manifest = {}
    for name, (draw, color, size, words) in SPRITES.items():
        im = Image.new("RGBA", (S, S), (0, 0, 0, 0))
        draw(ImageDraw.Draw(im))
        im = im.resize((OUT, OUT), Image.LANCZOS)
        im.save(HERE / f"{name}.png", optimize=True)
        manifest[name] = {"file": f"{name}.png", "default_color": color, "size": size, "words": words,
                          "source": f"drawn by make_sprites.py:{draw.__name__}() with PIL ImageDraw"}
    (HERE / "sprites.json").write_text(json.dumps(manifest, indent=1) + "\n")


if __name__ == "__main__":
    main()
