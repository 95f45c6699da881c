"""`studio episodes list|show|label|delete|restore|reindex|export`."""

from __future__ import annotations

import argparse
import json
import sys
from typing import get_args

from pydantic import ValidationError

from studio.commands.exceptions import CommandError, one_line, option_error
from studio.commands.options import open_library
from studio.episodes.exceptions import EpisodeLibraryError
from studio.episodes.library import DEFAULT_DATA_DIR, EpisodeLibrary
from studio.episodes.models import EpisodeList, EpisodeListItem, EpisodeSummary
from studio.episodes.query import MAX_PAGE, EpisodeQuery, SortColumn
from studio.recording.exceptions import RecordingError


def register(parser: argparse.ArgumentParser) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--data", default=DEFAULT_DATA_DIR, metavar="DIR",
                        help=f"data folder (default: {DEFAULT_DATA_DIR}/)")
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    p = sub.add_parser("list", parents=[common], help="list episodes (filter, sort, page)")
    p.add_argument("--json", action="store_true", help='print {"episodes": [...], "total": N}')
    which = p.add_mutually_exclusive_group()
    which.add_argument("--trashed", "--deleted", dest="trashed", action="store_true", help="list the trash instead")
    which.add_argument("--all", action="store_true", help="list live and deleted episodes")
    p.add_argument("--source", metavar="SOURCE", help="only episodes from this source (scripted, gizmo, ...)")
    p.add_argument("--success", choices=["yes", "no", "unlabelled"], help="only episodes with this success label")
    p.add_argument("--split", choices=["train", "validation", "test", "none"],
                   help="only episodes in this split ('none': no split assigned)")
    p.add_argument("--tag", metavar="TAG", help="only episodes with this tag")
    p.add_argument("--bed-min", type=float, metavar="CM", help="only bed heights of at least CM")
    p.add_argument("--bed-max", type=float, metavar="CM", help="only bed heights of at most CM")
    p.add_argument("--text", metavar="TEXT", help="only episodes whose notes contain TEXT (any case)")
    p.add_argument("--sort", choices=list(get_args(SortColumn)), default="created",
                   help="sort by this column (default: created; ties by id)")
    p.add_argument("--desc", action="store_true", help="sort descending")
    p.add_argument("--limit", type=int, metavar="N", help=f"at most N episodes, 1-{MAX_PAGE} (default: all)")
    p.add_argument("--offset", type=int, default=0, metavar="N", help="skip the first N matches")
    p.set_defaults(func=_list)

    p = sub.add_parser("show", parents=[common], help="show one episode")
    p.add_argument("episode", help="episode id (or its .mcap path inside the data folder)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_show)

    p = sub.add_parser("label", parents=[common], help="set labels of one episode")
    p.add_argument("episode")
    p.add_argument("--success", choices=["yes", "no", "unset"])
    p.add_argument("--phase-boundary", metavar="STEP", help="first step of the lift phase, or 'unset'")
    p.add_argument("--notes")
    p.add_argument("--split", choices=["train", "validation", "test", "unset"])
    p.add_argument("--tag", action="append", default=[], metavar="TAG", help="add a tag (repeatable)")
    p.add_argument("--untag", action="append", default=[], metavar="TAG", help="remove a tag (repeatable)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_label)

    for name, help_text in (("delete", "move episodes to the trash"),
                            ("restore", "bring episodes back from the trash")):
        p = sub.add_parser(name, parents=[common], help=help_text)
        p.add_argument("episodes", nargs="+", metavar="EPISODE")
        p.set_defaults(func=_delete_or_restore)

    p = sub.add_parser("reindex", parents=[common], help="rebuild the index from the episode files")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_reindex)

    p = sub.add_parser("export", parents=[common], help="export episodes as EIPL-style arrays")
    p.add_argument("--format", choices=["npz"], default="npz")
    p.add_argument("--out", required=True, metavar="FILE", help="the .npz file to write")
    p.add_argument("--ids", help="comma-separated episode ids (default: all live episodes)")
    p.add_argument("--split", choices=["train", "validation", "test"])
    p.add_argument("--success-only", action="store_true", help="only episodes labelled successful")
    p.add_argument("--steps", type=int, help="sequence length T (default: the shortest episode)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_export)


def _run(args: argparse.Namespace, action) -> int:
    library = open_library(args.data)
    try:
        return action(library)
    except BrokenPipeError:
        raise  # the reader left early (`| head`): main's quiet exit, not an error of ours
    except (EpisodeLibraryError, RecordingError, ValidationError, ValueError, OSError) as exc:
        raise CommandError(one_line(exc)) from exc
    finally:
        library.close()


def _list_item(library: EpisodeLibrary, s: EpisodeSummary) -> EpisodeListItem:
    return EpisodeListItem(id=s.id, file=str((library.data_dir / s.file).resolve()), steps=s.steps,
                           bed_height_cm=s.bed_height_cm, source=s.source, status=s.status, labels=s.labels,
                           labels_revision=s.labels_revision)


_QUERY_OPTIONS = {"source": "--source", "success": "--success", "split": "--split", "tag": "--tag",
                  "bed_height_min_cm": "--bed-min", "bed_height_max_cm": "--bed-max", "status": "--trashed/--all",
                  "text": "--text", "sort": "--sort", "order": "--desc", "offset": "--offset", "limit": "--limit",
                  "": "--bed-min/--bed-max"}  # "": the model-wide check (the range)


def _list_query(args: argparse.Namespace) -> EpisodeQuery:
    try:
        return EpisodeQuery(
            source=args.source, success=args.success, split=args.split, tag=args.tag,
            bed_height_min_cm=args.bed_min, bed_height_max_cm=args.bed_max,
            status="all" if args.all else "trashed" if args.trashed else "live", text=args.text,
            sort=args.sort, order="desc" if args.desc else "asc", offset=args.offset,
            limit=MAX_PAGE if args.limit is None else args.limit)
    except ValidationError as exc:
        raise option_error(exc, _QUERY_OPTIONS, "") from exc


def _query_all(library: EpisodeLibrary, query: EpisodeQuery, everything: bool) -> tuple[list[EpisodeSummary], int]:
    """The query's page, or (``everything``) every match from its offset on, page after page."""
    page = library.query(query)
    episodes = list(page.episodes)
    while everything and page.episodes and query.offset + len(episodes) < page.total:
        page = library.query(query.model_copy(update={"offset": query.offset + len(episodes)}))
        episodes += page.episodes
    return episodes, page.total


def _list(args: argparse.Namespace) -> int:
    query = _list_query(args)

    def action(library: EpisodeLibrary) -> int:
        episodes, total = _query_all(library, query, everything=args.limit is None)
        if args.json:
            print(EpisodeList(episodes=[_list_item(library, s) for s in episodes], total=total).model_dump_json())
            return 0
        if not episodes:
            filters = query.model_dump(exclude_defaults=True, exclude={"status", "sort", "order", "offset", "limit"})
            if total:
                print(f"no episodes past offset {query.offset} ({total} match)")
            elif filters:
                print(f"no episodes match the filters in {library.data_dir}")
            else:
                print(f"no episodes in {library.data_dir}"
                      + ("" if query.status == "trashed" else " (record some: studio demo --episodes 9)"))
            return 0
        print(f"{'id':<22} {'steps':>5} {'bed cm':>6} {'source':<10} {'status':<9} {'success':<7} {'split':<10} tags")
        for s in episodes:
            success = {None: "-", True: "yes", False: "no"}[s.labels.success]
            status = s.status + ("*" if s.deleted else "")
            print(f"{s.id:<22} {s.steps:>5} {s.bed_height_cm:>6.1f} {s.source:<10} {status:<9} {success:<7} "
                  f"{s.labels.split or '-':<10} {','.join(s.labels.tags)}")
        if any(s.deleted for s in episodes):
            print("* in the trash (studio episodes restore ID)")
        if len(episodes) < total:
            print(f"showing {query.offset + 1}-{query.offset + len(episodes)} of {total} (--offset N, --limit N)")
        return 0
    return _run(args, action)


def _show(args: argparse.Namespace) -> int:
    def action(library: EpisodeLibrary) -> int:
        s = library.get(args.episode)
        data = library.read(s.id)
        hard = [int(step) for step, mode in zip(data.step, data.impedance_mode) if mode == "hard"]
        phases = [(int(step), e["phase"]) for step, events in zip(data.step, data.events)
                  for e in events if e.get("type") == "phase"]
        info = {**json.loads(s.model_dump_json()), "path": str((library.data_dir / s.file).resolve()),
                "first_hard_step": hard[0] if hard else None,
                "phase_changes": [{"step": step, "phase": phase} for step, phase in phases]}
        if args.json:
            print(json.dumps(info))
            return 0
        for key, value in info.items():
            print(f"{key + ':':<20} {value}")
        return 0
    return _run(args, action)


def _label(args: argparse.Namespace) -> int:
    def action(library: EpisodeLibrary) -> int:
        current = library.get(args.episode)
        changes: dict = {}
        if args.success is not None:
            changes["success"] = {"yes": True, "no": False, "unset": None}[args.success]
        if args.phase_boundary is not None:
            if args.phase_boundary == "unset":
                changes["phase_boundary_step"] = None
            else:
                try:
                    changes["phase_boundary_step"] = int(args.phase_boundary)
                except ValueError as exc:
                    raise ValueError(f"--phase-boundary must be a step number or 'unset', got {args.phase_boundary!r}") from exc
        if args.notes is not None:
            changes["notes"] = args.notes
        if args.split is not None:
            changes["split"] = None if args.split == "unset" else args.split
        both = sorted(set(args.tag) & set(args.untag))
        if both:
            raise CommandError(f"--tag and --untag both name {', '.join(both)}: give each tag to one of them")
        if args.tag or args.untag:
            tags = [t for t in current.labels.tags if t not in args.untag]
            changes["tags"] = tuple(tags + [t for t in args.tag if t not in tags])
        s = library.label(current.id, **changes) if changes else current
        if args.json:
            print(s.labels.model_dump_json())
        else:
            print(f"{s.id}: {s.labels.model_dump()}")
        return 0
    return _run(args, action)


def _delete_or_restore(args: argparse.Namespace) -> int:
    def action(library: EpisodeLibrary) -> int:
        summaries = [library.get(ref) for ref in args.episodes]  # all valid before touching any
        for s in summaries:
            if args.action == "delete" and s.deleted:
                print(f"{s.id} is in the trash already ({library.trash_dir}; studio episodes restore {s.id})")
            elif args.action == "delete":
                library.delete(s.id)
                print(f"deleted {s.id} (moved to {library.trash_dir}; studio episodes restore {s.id})")
            elif not s.deleted:
                print(f"{s.id} is not in the trash: nothing to restore")
            else:
                library.restore(s.id)
                print(f"restored {s.id}")
        return 0
    return _run(args, action)


def _reindex(args: argparse.Namespace) -> int:
    def action(library: EpisodeLibrary) -> int:
        known = len(library.warnings)  # printed already when the folder was opened
        count = library.reindex()
        shown = set(library.warnings[:known])
        for line in dict.fromkeys(w for w in library.warnings[known:] if w not in shown):  # each one once
            print(f"studio episodes: warning: {line}", file=sys.stderr)
        print(json.dumps({"episodes": count}) if args.json else f"indexed {count} episodes in {library.data_dir}")
        return 0
    return _run(args, action)


def _export(args: argparse.Namespace) -> int:
    def action(library: EpisodeLibrary) -> int:
        refs = [r.strip() for r in (args.ids or "").split(",") if r.strip()]
        twice = sorted({r for r in refs if refs.count(r) > 1})
        if twice:
            raise CommandError(f"--ids names {', '.join(twice)} twice: each episode once")
        result = library.export_npz(args.out, refs=refs or None, split=args.split,
                                    success_only=args.success_only, steps=args.steps)
        if args.json:
            print(json.dumps({"path": str(result.path), "episodes": list(result.episode_ids), "steps": result.steps}))
        else:
            print(f"wrote {result.path}: {len(result.episode_ids)} episodes x {result.steps} steps")
        return 0
    return _run(args, action)
