// cupflow_mumps: sequential MUMPS for FreeFEM with the controls cupflow needs.
//
// FreeFEM's own MUMPS_seq plugin fixes MUMPS's controls.  This one takes them
// from the script and keeps the analysis between matrices of one pattern:
//
//   load "cupflow_mumps"
//   set(A, solver = sparsesolver, sym = 1,
//       lparams = [i1, v1, i2, v2, ...],    // ICNTL(i) = v pairs
//       dparams = [j1, w1, ...]);           // CNTL(j) = w pairs
//
// Three lparams indices are not MUMPS controls: [0, 1] keeps the last
// analysis (ordering and symbolic factorisation) and reuses it for the next
// matrix with the same sparsity pattern, as a Newton loop's tangents have;
// [-1, s] sets MUMPS's SYM for a half matrix (2, the default: general
// symmetric with pivoting; 1: LDL^T without pivoting, as FreeFEM's MUMPS_seq
// does, faster, valid when no small pivot appears: check the residual);
// [-2, v] prints MUMPS's statistics (v > 2).  Useful controls: ICNTL(7) ordering, ICNTL(14) workspace increase
// (%), ICNTL(22) = 1 out-of-core factors, ICNTL(35) = 2 block low-rank
// factorisation with CNTL(7) its dropping tolerance, ICNTL(37) compressed
// contribution blocks, ICNTL(10) iterative refinement steps.
//
// A failure (INFO(1) < 0) is printed and every solution of that matrix is NaN.
//
// Build: ff-c++ -auto cupflow_mumps.cpp (see cupflow/plugin.py).

//ff-c++-LIBRARY-dep: mumps_seq blas libseq fc pthread
//ff-c++-cpp-dep:

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <vector>
using namespace std;

#include "ff++.hpp"

#include "mumps_seq/mpi.h"
#include "dmumps_c.h"

namespace {

const int kJobInit = -1, kJobEnd = -2, kJobAnalyse = 1, kJobFactor = 2, kJobSolve = 3;
const int kCommWorld = -987654;

// One MUMPS instance with its matrix's pattern in coordinate form (MUMPS keeps
// pointers to it; the values are FreeFEM's own array, read by the factorisation).
struct Instance {
  DMUMPS_STRUC_C id;
  vector< int > irn, jcn;
  bool analysed = false;

  explicit Instance(int sym) {
    memset(&id, 0, sizeof(id));
    id.job = kJobInit;
    id.par = 1;
    id.sym = sym;
    id.comm_fortran = kCommWorld;
    dmumps_c(&id);
    // out-of-core files in the work folder (FreeFEM's cwd) unless MUMPS_OOC_TMPDIR says otherwise
    if (!getenv("MUMPS_OOC_TMPDIR")) strcpy(id.ooc_tmpdir, ".");
    strcpy(id.ooc_prefix, "cupflow_ooc_");
  }
  ~Instance( ) {
    id.job = kJobEnd;
    dmumps_c(&id);
  }
  int &icntl(int i) { return id.icntl[i - 1]; }
  double &cntl(int i) { return id.cntl[i - 1]; }
  bool same_pattern(const vector< int > &r, const vector< int > &c) const { return r == irn && c == jcn; }
};

// Bad parameters are a broken script: say so and stop (FreeFEM would go on after an ErrorExec here).
void refuse(const char *why) {
  cout << "cupflow_mumps: " << why << endl;
  cerr << "cupflow_mumps: " << why << endl;
  exit(1);
}

// The analysis kept for reuse (lparams [0, 1]): at most one, not in use by a live solver.
Instance *kept = nullptr;

void release_kept( ) {
  delete kept;
  kept = nullptr;
}

}    // namespace

class CupflowMumps : public VirtualSolver< int, double > {
 public:
  // kinds of matrix taken: 1 unsymmetric, 2 symmetric, 4 positive, 8 indefinite, 16 sequential
  static const int orTypeSol = 1 | 2 | 4 | 8 | 16;
  typedef HashMatrix< int, double > HMat;
  HMat &A;
  Instance *inst = nullptr;
  vector< pair< int, long > > icntls;
  vector< pair< int, double > > cntls;
  bool reuse = false;
  bool failed = false;
  int symmode = 2;    // MUMPS SYM for a half matrix: 2 general symmetric, 1 positive definite
  long verb;
  int cs = 0, cn = 0;

  CupflowMumps(HMat &AA, const Data_Sparse_Solver &ds, Stack)
    : VirtualSolver< int, double >(AA.half ? 1 : 0), A(AA), verb(ds.verb) {
    const KN< long > &lp = ds.lparams;
    const KN< double > &dp = ds.dparams;
    if (lp.N( ) % 2 || dp.N( ) % 2) refuse("lparams and dparams are (index, value) pairs");
    for (int k = 0; k + 1 < lp.N( ); k += 2) {
      if (lp[k] == 0)
        reuse = lp[k + 1] != 0;
      else if (lp[k] == -1)
        symmode = lp[k + 1] == 1 ? 1 : 2;
      else if (lp[k] == -2)
        verb = lp[k + 1];
      else if (lp[k] < 1 || lp[k] > 60)
        refuse("an ICNTL index is out of 1..60");
      else
        icntls.push_back(make_pair(int(lp[k]), lp[k + 1]));
    }
    for (int k = 0; k + 1 < dp.N( ); k += 2) {
      if (dp[k] < 1 || dp[k] > 15) refuse("a CNTL index is out of 1..15");
      cntls.push_back(make_pair(int(dp[k]), dp[k + 1]));
    }
  }

  ~CupflowMumps( ) {
    if (inst && reuse && inst->analysed) {
      release_kept( );
      kept = inst;    // keep the analysis for the next matrix of this pattern
    } else {
      delete inst;
    }
    inst = nullptr;
  }

  void controls( ) {
    Instance &m = *inst;
    m.icntl(1) = 6;                     // errors, always (to the log)
    m.icntl(2) = -1;                    // diagnostics
    m.icntl(3) = verb > 2 ? 6 : -1;    // global information
    m.icntl(4) = verb > 2 ? 2 : 0;
    m.icntl(5) = 0;     // assembled matrix
    m.icntl(18) = 0;    // centralised
    for (auto &c : icntls) m.icntl(c.first) = int(c.second);
    for (auto &c : cntls) m.cntl(c.first) = c.second;
  }

  // A failed phase is reported and poisons the solutions (NaN) instead of
  // stopping the script: the templates test every solution and cut the load
  // step or record the failure, which an exception here would bypass.
  bool ok(const char *what) {
    int info1 = inst->id.info[0];
    if (info1 < 0) {
      cout << "cupflow_mumps: " << what << " failed, INFO(1) = " << info1 << ", INFO(2) = " << inst->id.info[1]
           << endl;
      failed = true;
    }
    return !failed;
  }

  void fac_init( ) {
    ffassert(A.n == A.m);
    failed = false;
    int sym = A.half ? symmode : 0;
    vector< int > irn(A.nnz), jcn(A.nnz);
    A.CSR( );
    for (int i = 0; i < A.n; ++i)
      for (int k = A.p[i]; k < A.p[i + 1]; ++k) {
        irn[k] = i + 1;
        jcn[k] = A.j[k] + 1;
      }
    if (inst == nullptr && kept && reuse && kept->id.sym == sym && kept->id.n == A.n && kept->same_pattern(irn, jcn)) {
      inst = kept;    // the pattern's analysis is still valid
      kept = nullptr;
    } else {
      if (inst == nullptr && kept) release_kept( );    // another pattern: free its factors first
      delete inst;
      inst = new Instance(sym);
      inst->irn.swap(irn);
      inst->jcn.swap(jcn);
    }
    DMUMPS_STRUC_C &id = inst->id;
    id.n = A.n;
    id.nnz = A.nnz;
    id.irn = inst->irn.data( );
    id.jcn = inst->jcn.data( );
    id.a = A.aij;    // CSR order, as irn and jcn
  }

  void fac_symbolic( ) {
    if (inst->analysed) {
      if (verb > 1) cout << "cupflow_mumps: analysis reused, n = " << A.n << endl;
      return;
    }
    controls( );
    inst->id.job = kJobAnalyse;
    dmumps_c(&inst->id);
    inst->analysed = ok("analysis");
  }

  void fac_numeric( ) {
    if (failed) return;
    A.CSR( );    // the values may have been reassembled since fac_init
    inst->id.a = A.aij;
    controls( );
    inst->id.job = kJobFactor;
    dmumps_c(&inst->id);
    if (ok("factorisation") && verb > 1)
      cout << "cupflow_mumps: factorised n = " << A.n << ", peak memory " << inst->id.infog[21]
           << " MB (INFOG(22)), factor entries " << inst->id.infog[28] << endl;
  }

  void poison(double *x, int N) {
    for (long k = 0; k < long(N) * A.n; ++k) x[k] = nan("");
  }

  void dosolver(double *x, double *b, int N, int trans) {
    DMUMPS_STRUC_C &id = inst->id;
    if (failed) return poison(x, N);
    inst->icntl(9) = trans == 0;
    id.nrhs = N;
    id.lrhs = id.n;
    for (long k = 0; k < long(N) * id.n; ++k) x[k] = b[k];
    id.rhs = x;
    id.job = kJobSolve;
    dmumps_c(&id);
    if (!ok("solve")) poison(x, N);
  }

  void UpdateState( ) {
    if (A.GetReDoNumerics( )) cn++;
    if (A.GetReDoSymbolic( )) cs++;
    this->ChangeCodeState(A.n, cs, cn);
  }
};

struct SeqMpi {
  SeqMpi( ) {
    int argc = 0;
    char **argv = 0;
    MPI_Init(&argc, &argv);
  }
  ~SeqMpi( ) {
    release_kept( );
    MPI_Finalize( );
  }
};
static SeqMpi seq_mpi;

static void Load_Init( ) {
  addsolver< CupflowMumps >("CUPFLOWMUMPS", 60, 3);    // sparsesolver, symmetric or not
  setptrstring(def_solver, "CUPFLOWMUMPS");
}
LOADFUNC(Load_Init)
