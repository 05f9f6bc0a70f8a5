"""``charanim edit FITTED.usd``: correct a fit's correspondences in a browser, live."""

from __future__ import annotations


def add_parser(sub, parents):
    p = sub.add_parser(
        "edit",
        parents=parents,
        help="correct a fit in the browser: drag the correspondences, see the mesh follow, save",
        description="Serve an editor for a fitted stage on 127.0.0.1 only, at one URL with a random "
        "token (printed once). Drag the pairs along the contour, add or remove them, undo and redo; the "
        "mesh and the fit's figures follow while dragging, the 3D view on release. Save writes a new fit "
        "layer NAME_edit.EXT beside the fit layer (the input is never modified unless --in-place); "
        "`charanim fit TEMPLATE IMAGE --from-stage SAVED` reproduces it. Ctrl-C stops the server.",
        epilog="example: charanim fit sample_stages/template_humanoid.usda sample_stages/character.png "
        "-o fitted.usda && charanim edit fitted.usda --open",
    )
    p.add_argument("stage", help="fitted stage (charanim fit's output, or charanim run's root stage)")
    p.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default: any free port)")
    p.add_argument("--open", action="store_true", help="open the URL in the default browser")
    p.add_argument("--in-place", action="store_true", help="Save replaces the fit layer itself")
    p.add_argument("--skel-root", help="the fitted SkelRoot, when the stage has several")
    p.set_defaults(func=run)


def run(args) -> int:
    from charanim_usd.edit.server import EditServer

    # the page is served at once and its API waits for the session, so the browser loads the page
    # while the template and the drawing are read, and draws them while the solver is factored
    server = EditServer(None, args.port, in_place=args.in_place).start()
    print(server.url, flush=True)
    if args.open:
        import webbrowser

        webbrowser.open(server.url)
    try:
        from charanim_usd.edit.session import EditSession  # the solver's modules: after the URL

        # the inputs are read here; the factorization goes on in a thread while the page draws them
        session = EditSession(args.stage, skel_root=args.skel_root, background=True)
        server.attach(session)
        session.wait_ready()
    except BaseException:
        server.stop()
        raise
    server.wait()  # until Ctrl-C
    return 0
