from lightstage.nodes.runtime.spec import NodeSpec, Param, Sub

SPEC = NodeSpec(
    type="recorder",
    help="Records topics to MCAP files (verbatim, chunked, compressed, split by size or duration).",
    params={
        "topics": Param("list", ["lights/session", "lights/state", "lights/end", "*/frames", "*/notices"],
                        "topics or globs to record (default: what reprocessing a capture needs)"),
        "output_dir": Param("str", "recordings", "folder for the .mcap files"),
        "name": Param("str", "", "file stem (default: capture-<date>-<time>)"),
        "compression": Param("str", "lz4", "compression of the chunks of small messages", choices=("lz4", "zstd",
                                                                                                  "none")),
        "compress_large": Param("bool", False, "also compress messages of chunk_mb or more (frames): noisy 16-bit "
                                "photographs shrink ~5 % (lz4) / ~27 % (zstd) for a large throughput cost"),
        "chunk_mb": Param("float", 4.0, "chunk size; larger messages get a chunk each", minimum=0.01),
        "split_mb": Param("float", 0.0, "start a new file past this size (0: never)", minimum=0.0),
        "split_s": Param("float", 0.0, "start a new file after this long (0: never)", minimum=0.0),
        "queue_mb": Param("float", 128.0, "writer queue; when full the publishers wait (small: it must drain "
                          "within the shutdown budget)", minimum=1.0),
        "fsync": Param("bool", False, "fsync after every chunk (survives power loss, costs throughput)"),
        "io": Param("str", "direct", "direct: O_DIRECT past the page cache, at the disk's speed (buffered where the "
                    "file system refuses it); buffered: through the page cache", choices=("direct", "buffered")),
    },
    subscribes={"topics": Sub([], None, "reliable", optional=True, topics_param="topics", raw=True,
                              help="everything to record, undecoded")},
)
