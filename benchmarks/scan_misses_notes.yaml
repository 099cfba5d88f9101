# Why each model misses a scan-benchmark goal and what would fix it (benchmarks/scan_misses.py joins these in).
# Written from the pictures `python benchmarks/scan_misses.py --pictures 8` draws (the true surface coloured by its
# signed distance to the fit) and from the ladder columns, for scans_6053210 / external_24d03f5 (and checked again on
# scans_3949658 / external_3949658, where poor fits are tried with other seeds). "wall" is 2V/A of
# the true part over its diagonal; "offset IoU" the IoU a wall of that thickness keeps when both faces sit the fit's
# cd_surface out: where it is close to the measured IoU, the IoU loss is surface precision on a thin part, not a
# wrong tree.
models:
  "131":
    why: "cage of thin bars and walls (wall 1.7 % of the diagonal): 0.2 % surface error already halves the IoU; the
      exact-normal fit (0.81; 0.66 before poor fits got other seeds) still misses bars, and estimated normals blend
      the two faces of each bar"
    fix: "bars as one box between two parallel plane detections (a thin-wall pair), normals estimated per side of a
      wall; the remaining IoU is surface precision"
  "129":
    why: "swirl disc: curved spiral vanes no box, cylinder, sphere, cone or torus follows; the fit is a patchwork of
      boxes (red and blue halves of each vane), worse again where the views miss the vanes' undersides"
    fix: "a swept / extruded-profile primitive (or a supershape body in the disc's frame); not a threshold"
  "140":
    why: "flat frame 0.455 thick on a 10 x 3.2 plate (wall 1.0 % of the diagonal): CD is fine (0.003) but IoU follows
      surface precision (offset IoU 0.71); from above the openings are filled, the tree is worse than the hull and
      the guard returns the hull (IoU 0.13)"
    fix: "thickness measured between the two faces of each bar; from above, close each seen top face down by its
      measured rim height instead of to the lowest seen point"
  "139":
    why: "grid of thin bars (wall 2.6 %): the exact-normal fit is already 0.76; the views hide the bars' inner faces,
      and the assembly fills between the bars (blue)"
    fix: "as 131 (bars from plane pairs); the gaps carved where the scan shows through them (needs the sensor poses)"
  "142":
    why: "thin bracket with triangular cut-outs (wall 2.9 %): offset IoU 0.77 against 0.73 measured: surface
      precision on thin walls, plus estimated normals smearing the cut-outs' edges (uniform 0.76 against exact 0.83)"
    fix: "per-side normals at thin walls; snap each wall to its measured thickness"
  "127":
    why: "slots and a recess on a bent bracket: in full_clean the slot between the two arms is filled (blue) and one
      arm edge missing (red); full_noisy of the same views fits it (0.944), so this is the search landing in another
      tree, not missing data: the first fit is poor and the best of the four seeds tried keeps 0.79 (seeds 0-3 of a
      side run gave 0.74-0.94)"
    fix: "more seeds, or a second assembly start aimed at the region whose scan points sit off the fit"
  "130":
    why: "two deep slots (seen 0.71: their floors and inner walls are out of every view) are filled (blue)"
    fix: "unknowable from xyz alone: free-space carving from the scanner's viewpoints, or views into the slots"
  "155":
    why: "thin plate with bosses (wall 2.5 %): offset IoU 0.85 against 0.85 measured in full_clean; from above the
      underside recesses are filled (top4 0.23)"
    fix: "surface precision on thin parts; from above, a seen-side closure that keeps the rim thickness"
  "117":
    why: "ring with a thin upright tab (wall 2.8 %): the exact-normal fit is 0.89 already (the tab's holes and thin
      ring wall), offset IoU 0.87"
    fix: "surface precision on thin walls (snap both faces of the tab); from above the ring's underside is guessed"
  "068":
    why: "plate with 16 small holes (wall 3.5 %): small holes lost or under-sized (blue rings in the picture);
      normals at the holes' rims blend"
    fix: "hole detection from the circular rims on the plate (the holes have too few points for RANSAC cylinders
      after down-sampling)"
  "144":
    why: "a round pocket with inner bosses (seen 0.88: the pocket floor is out of the views) is filled (blue)"
    fix: "unknowable from xyz alone: free-space carving from the viewpoints, or more views"
  "159":
    why: "plate with grooves (seen 0.78): the grooves' floors are out of the views and are filled (blue stripes)"
    fix: "as 144"
  "081":
    why: "boss on an upright plate: the boss's inner faces are hidden in full_clean (blue); from above the plate's
      back is filled"
    fix: "as 144; from above, the seen-side closure"
  "167":
    why: "wheels on an axle (seen 0.87): the gaps between the wheels are out of the views and filled (blue)"
    fix: "as 144"
  "082":
    why: "the estimated normals (uniform 0.95 against exact 0.98) and views (0.94) each cost a little; within
      0.01 of the goal"
    fix: "-"
  "156":
    why: "bracket with two round windows: uniform at 0.86 while the scanner's views get 0.97: one window's rim is
      fitted as material (red) in that tree; a search outcome (full_noisy's poor first fit, 0.85, became 0.97 with
      the other seeds), but the uniform fit's verdict is good, so it is not tried again"
    fix: "a retry trigger that also sees a good verdict's regional misfit"
  spot:
    why: "organic cow: no primitive set fits it; the tree is capped at 24 primitives"
    fix: "out of scope for a CSG of analytic primitives (the fallback mesh is the honest answer)"
  "114":
    why: "thin disc (wall 1.8 %) with a small inner rib: from above the rib's underside and the disc's bottom are
      guessed (red: the rib is missing)"
    fix: "from above: the seen-side closure; the rib from its plane pair"
  "160":
    why: "many small faces (52 in the ground truth); the tree is capped at 24 primitives and the middle block is
      fitted in the wrong place (red and blue); 8 % of the estimated normals inward in full_clean"
    fix: "a larger primitive budget for parts with many faces, and the orientation repair per connected piece"
  "147":
    why: "frame of thin bars (wall 1.8 %): the corners' small blocks are mis-sized (red / blue at the corners)"
    fix: "as 131"
  "161":
    why: "a U-groove in a block: full_clean fills the groove (blue) where full_noisy of the same views does not;
      31 % of the estimated normals are inward before the segmentation's ray-parity repair puts them out (0.8 %
      after)"
    fix: "the orientation repair's trigger per connected piece; from above, the groove's floor is unseen"
  nine_cuboids:
    why: "a cavity between the cuboids is out of the views (seen 0.83) and filled"
    fix: "as 144"
  two_cuboids_one_cylinder:
    why: "from above, the fit runs 18 % past the part's diagonal: the unseen underside was closed to a wrong floor"
    fix: "from above, close the underside at the lowest seen rim, never past the seen box"
  "096":
    why: "open rectangular frames seen from above: the frames' insides and undersides are filled (blue)"
    fix: "the seen-side closure; free-space carving where the sensor poses are known"
  "162":
    why: "dome with inner features: from above the guard found the tree past the scan's box (reach 0.29) and
      returned the hull"
    fix: "from above, a closure that keeps the seen dome shell instead of a solid"
  six_cuboids:
    why: "from above the hidden faces between the stacked cuboids are guessed; the tree is over-segmented (x2.3)"
    fix: "the seen-side closure"
  "067":
    why: "wheel with six holes: from above the holes' lower halves are filled (blue rings)"
    fix: "holes carved through when their rims are seen and no surface is seen below them"
  "158":
    why: "from above the underside cut-outs are filled (blue)"
    fix: "the seen-side closure"
speed: "The CLI median is 8.83 s on this host (imports 1.85 s against 1.23 s on the host of cli_speed_df492c0, where
  the median was 5.98 s); the assembly is the largest stage (median 4.7 s at 1 thread: two full-resolution
  manifold3d evaluations, the candidates' inside test, the labelled samples) and the slowest assemblies are those with
  many candidates (117: 2,736 against a median of 326; 131, 155, 139, 160) or a capped tree (spot, 24 primitives). At df492c0's host speed the measured ratio (0.85) puts the median near 5.1 s: the
  goal needs the assembly's candidate test to scale with the candidates that survive, not all of them."
