# The symbolic Kitchen's data: iTHOR's object semantics for the thesis's 20 objects, the 44
# primitive actions, the pre-encoded options' targets, the thesis's Table 5 tasks and the layout
# statistics of the 30 iTHOR kitchens (from ai2thor / ALFRED / ProcTHOR; see docs/envs/kitchen.md).
# Loaded and validated by optlib.envs.kitchen.spec; nothing here is repeated in Python.

# Row order of the 20 x 34 state matrix (the thesis's object numbering).
objects:
  - Apple
  - Bottle
  - Bowl
  - Bread
  - BreadSliced
  - CounterTop
  - Cup
  - DiningTable
  - Egg
  - EggCracked
  - Microwave
  - Mug
  - Pan
  - PepperShaker
  - Plate
  - Pot
  - SaltShaker
  - StoveBurner
  - Toaster
  - WineBottle

# The 14 attribute columns (then the 20 containment columns).
attributes:
  - isPickedUp
  - isCooked
  - isBroken
  - isSliced
  - isOpen
  - fillLiquid==coffee
  - fillLiquid==water
  - fillLiquid==wine
  - visible
  - interactable
  - pitchDown
  - pitchUp
  - angleLeft
  - angleRight

# Furniture built into the kitchen (never picked up). Each has surface points on the floor grid.
fixtures: [CounterTop, DiningTable, Microwave, StoveBurner, Toaster]

# Objects that appear only through an action (absent, all-zero rows, until then).
spawned:
  BreadSliced: {from: Bread, by: SliceBread}
  EggCracked: {from: Egg, by: BreakEgg}

# iTHOR PlacementRestrictions for the 20 objects: held object -> receptacles it may be put on/in.
compatible:
  Apple: [Pot, Pan, Bowl, Microwave, Plate, DiningTable, CounterTop]
  Bottle: [DiningTable, CounterTop]
  Bowl: [Microwave, DiningTable, CounterTop]
  Bread: [Microwave, DiningTable, CounterTop, Plate]
  BreadSliced: [Microwave, DiningTable, CounterTop, Plate, Toaster]
  Cup: [Microwave, DiningTable, CounterTop]
  Egg: [Pot, Pan, Bowl, Microwave, Plate, DiningTable, CounterTop]
  EggCracked: [Pot, Pan, Bowl, Microwave, Plate, DiningTable, CounterTop]
  Mug: [Microwave, Plate, DiningTable, CounterTop]
  Pan: [DiningTable, CounterTop, StoveBurner]
  PepperShaker: [DiningTable, CounterTop]
  Plate: [Microwave, DiningTable, CounterTop]
  Pot: [StoveBurner, DiningTable, CounterTop]
  SaltShaker: [DiningTable, CounterTop]
  WineBottle: [DiningTable, CounterTop]

# How many objects a receptacle holds directly. Fixtures: one object per surface point (a 0.25 m
# cell of counter, table or a burner; the Microwave and the Toaster have one point each).
capacity:
  Bowl: 1
  Pan: 1
  Pot: 1
  Plate: 2

# What heat does: cooker -> objects it cooks (anywhere inside it, transitively).
cooks:
  Microwave: [Egg, EggCracked]
  StoveBurner: [Egg, EggCracked]   # only inside a Pan or Pot that stands on a burner
  Toaster: [BreadSliced]

sliceable: [Apple, Bread]
fillable: [Mug, Bottle, Cup]

# The 44 primitive actions, in index order. Pickup/Put lists follow the object order.
actions:
  navigation: [MoveAhead, RotateLeft, RotateRight, RotateLeftHard, RotateRightHard, Rotate180, LookUp, LookDown]
  pickup: [Apple, Bottle, Bowl, Bread, BreadSliced, Cup, Egg, EggCracked, Mug, Pan, PepperShaker, Plate, Pot, SaltShaker, WineBottle]
  put: [Bowl, CounterTop, DiningTable, Microwave, Pan, Plate, Pot, StoveBurner, Toaster]
  other:
    - [SliceApple, slice, Apple]
    - [SliceBread, slice, Bread]
    - [BreakEgg, break, Egg]
    - [ToggleOnMicrowave, toggle_on, Microwave]
    - [ToggleOnToaster, toggle_on, Toaster]
    - [ToggleOnStoveBurner, toggle_on, StoveBurner]
    - [ToggleOffMicrowave, toggle_off, Microwave]
    - [OpenMicrowave, open, Microwave]
    - [CloseMicrowave, close, Microwave]
    - [FillMugWithCoffee, fill, Mug]
    - [FillBottleWithCoffee, fill, Bottle]
    - [FillCupWithCoffee, fill, Cup]

# The thesis's Table 5: recipes (option sequences) and reward conditions. A condition is
# [in, X, Y] (X directly inside/on Y) or [<attribute>, X] (the attribute is set on X). The goal
# values are taken from running the recipe on the same kitchen at reset.
tasks:
  put_crockery_bottle_on_table_countertop-v000:
    recipe: [pickup_bottle, puton_countertop]
    conditions: [[in, Bottle, CounterTop]]
  serve_beverage_coffee_on_table_countertop-v002:
    recipe: [fill_mug_with_coffee, pickup_mug, puton_countertop]
    conditions: [[in, Mug, CounterTop], [fillLiquid==coffee, Mug]]
  put_egg_on_plate-v000:
    recipe: [pickup_egg, puton_plate]
    conditions: [[in, Egg, Plate]]
  put_egg_on_countertop-v000:
    recipe: [pickup_egg, puton_countertop]
    conditions: [[in, Egg, CounterTop]]
  serve_coffee_egg_on_table_countertop-v000:
    # Table 5 lists puton_countertop twice; the second is a typo (it would need a held object).
    recipe: [fill_bottle_with_coffee, pickup_bottle, puton_countertop, break_egg, pickup_eggcracked, puton_countertop]
    conditions: [[in, Bottle, CounterTop], [fillLiquid==coffee, Bottle], [isBroken, Egg], [in, EggCracked, CounterTop]]
  serve_microwaved_egg_on_table_countertop-v000:
    recipe: [break_egg, pickup_eggcracked, puton_microwave, cookon_microwave, pickup_eggcracked, puton_countertop]
    conditions: [[in, EggCracked, CounterTop], [isCooked, EggCracked], [isOpen, Microwave]]

# Procedural layouts (statistics of the 30 iTHOR kitchen floor plans).
layout:
  grid: 0.25              # metres per floor cell
  room_cells: [7, 19]     # room side in cells (inclusive range), sampled per side
  walkable: [27, 268]     # reachable floor cells, as in iTHOR (median ~99)
  counter_depth: 2        # cells
  counter_height: {median: 0.95, low: [0.86, 1.0], high: [1.0, 1.36], p_high: 0.2}
  microwave_above_stove: 0.3   # else on a counter, 0.12-0.2 m above its surface
  microwave_high: [1.5, 1.75]
  table_height: 0.8
  burner_drop: 0.03       # burners sit this far below the counter surface
  p_table: 0.7            # tried in this share of kitchens: fits in ~16 of 30 (small rooms refuse)
  p_fridge: 0.7           # a 2x2 block of counter replaced by a fridge (an obstacle)
  camera_height: 1.58     # iTHOR's standing camera
  view_range: 10.0        # the thesis's enlarged visibility range (m)
  interact_range: 1.5     # iTHOR's visibilityDistance (m)
  # Teleport poses prefer this floor distance to the target (iTHOR: median 0.93 m, quartiles
  # 0.78-1.08), at `weight` metres of travel per metre off.
  interact_distance: {median: 0.93, weight: 1.5}
  fov: 90.0               # degrees, horizontal and vertical
  bin: 35.0               # relative pitch / angle bins: < -35, -35..35, > 35 degrees
  horizons: [-30, 0, 30, 60]   # camera horizon steps (positive = looking down)
  max_tries: 60           # layouts tried before a LayoutError
  # Initial receptacles of the movable objects: [receptacle, weight] (ProcTHOR frequencies).
  placement:
    Plate: [[DiningTable, 0.39], [CounterTop, 0.15]]
    Bowl: [[DiningTable, 0.36], [CounterTop, 0.19]]
    Pan: [[StoveBurner, 0.5], [CounterTop, 0.13]]
    Pot: [[StoveBurner, 0.4], [CounterTop, 0.13]]
    Apple: [[DiningTable, 0.24], [CounterTop, 0.16], [Bowl, 0.08], [Plate, 0.04]]
    Mug: [[DiningTable, 0.24], [CounterTop, 0.13]]
    Bread: [[CounterTop, 0.21], [DiningTable, 0.05]]
    Cup: [[CounterTop, 0.16], [DiningTable, 0.05]]
    Egg: [[CounterTop, 0.06], [Bowl, 0.03], [DiningTable, 0.02]]
    SaltShaker: [[CounterTop, 0.27], [DiningTable, 0.05]]
    PepperShaker: [[CounterTop, 0.27], [DiningTable, 0.05]]
    Bottle: [[CounterTop, 0.2], [DiningTable, 0.05]]
    WineBottle: [[CounterTop, 0.2], [DiningTable, 0.05]]
  # Initial liquids: object -> [liquid, probability].
  liquids:
    WineBottle: [wine, 1.0]
    Mug: [water, 0.15]
    Cup: [water, 0.15]
    Bottle: [water, 0.15]
